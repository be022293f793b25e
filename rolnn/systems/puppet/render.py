"""Offscreen frames of the puppet scene with MuJoCo's OpenGL renderer, for the book.

MuJoCo picks its GL platform from ``MUJOCO_GL`` when it is first imported, so the frames are drawn in a child
process with ``MUJOCO_GL=egl`` (or ``osmesa`` as the fallback): the physics in this process never needs GL,
and a machine without any GL gets ``None`` and a reason instead of a crash (the plots then fall back to the
keypoints). ``python -m rolnn.systems.puppet.render IN.npz OUT.npz`` is the child's entry point.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rolnn.systems.puppet.scene import Puppet, PuppetParams

BACKENDS = ("egl", "osmesa")


CAMERA = {"lookat": (0.0, 0.0, 1.05), "distance": 1.35, "azimuth": 90.0, "elevation": -8.0}
"""The free camera of the book's frames: in front of the puppet (looking along +y), slightly above."""


@dataclass
class Frames:
    images: np.ndarray  # (K, H, W, 3) uint8
    backend: str


def render_states(qpos: np.ndarray, width: int = 320, height: int = 360, camera: dict | None = None,
                  params: object | None = None, backends: tuple[str, ...] = BACKENDS, timeout: float = 300.0
                  ) -> tuple[Frames | None, str]:
    """Render the puppet at MuJoCo states ``qpos`` (K, nq). Returns (Frames, "") or (None, why not)."""
    qpos = np.asarray(qpos, dtype=float)
    if qpos.ndim != 2:
        raise ValueError(f"qpos must have shape (K, nq), got {qpos.shape}")
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise ValueError(f"width and height must lie in [16, 4096], got {width} x {height}")
    params = params if params is not None else PuppetParams()
    spec = {"width": width, "height": height, "camera": {**CAMERA, **(camera or {})}, "params": params.to_dict()}
    reasons = []
    with tempfile.TemporaryDirectory(prefix="rolnn-render-") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(src, qpos=qpos, spec=np.array(json.dumps(spec)))
        for backend in backends:
            env = {**os.environ, "MUJOCO_GL": backend}
            env.pop("PYOPENGL_PLATFORM", None)
            try:
                proc = subprocess.run([sys.executable, "-m", "rolnn.systems.puppet.render", str(src), str(dst)],
                                      env=env, capture_output=True, text=True, timeout=timeout, check=False)
            except subprocess.TimeoutExpired:
                reasons.append(f"{backend}: timed out after {timeout:.0f} s")
                continue
            if proc.returncode == 0 and dst.is_file():
                with np.load(dst, allow_pickle=False) as f:
                    return Frames(images=f["images"].copy(), backend=backend), ""
            last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            reasons.append(f"{backend}: {last}")
    return None, "; ".join(reasons)


def _child(src: str, dst: str) -> None:
    import mujoco

    with np.load(src, allow_pickle=False) as f:
        qpos = f["qpos"]
        spec = json.loads(str(f["spec"]))
    puppet = Puppet(PuppetParams(**spec["params"]))
    m = puppet.mj_model
    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = spec["camera"]["lookat"]
    cam.distance = spec["camera"]["distance"]
    cam.azimuth = spec["camera"]["azimuth"]
    cam.elevation = spec["camera"]["elevation"]
    images = []
    with mujoco.Renderer(m, spec["height"], spec["width"]) as renderer:
        for x in qpos:
            d.qpos[:] = x
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=cam)
            images.append(renderer.render().copy())
    np.savez_compressed(dst, images=np.asarray(images, dtype=np.uint8))


if __name__ == "__main__":
    _child(sys.argv[1], sys.argv[2])
