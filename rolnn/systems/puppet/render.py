"""Offscreen frames of the puppet scene with MuJoCo's OpenGL renderer, for the book.

MuJoCo picks its GL platform from ``MUJOCO_GL`` when it is first imported, so the frames are drawn in a child
process with ``MUJOCO_GL=egl`` (or ``osmesa`` as the fallback): the physics in this process never needs GL,
and a machine without any GL gets ``None`` and a reason instead of a crash (the plots then fall back to the
keypoints). The child stays up for the calls after the first (one per backend; starting one costs ~4 s of
imports, a frame ~0.3 s): ``python -m rolnn.systems.puppet.render --serve`` reads ``IN.npz<TAB>OUT.npz`` lines and
answers ``ok`` or ``error <why>``; ``python -m rolnn.systems.puppet.render IN.npz OUT.npz`` renders one file.
"""

from __future__ import annotations

import atexit
import json
import os
import select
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
            child = _CHILDREN.get(backend) or _Child(backend)
            why = child.request(src, dst, timeout)
            if not why and dst.is_file():
                _CHILDREN[backend] = child
                with np.load(dst, allow_pickle=False) as f:
                    return Frames(images=f["images"].copy(), backend=backend), ""
            child.close()
            _CHILDREN.pop(backend, None)
            reasons.append(f"{backend}: {why or 'no frames written'}")
    return None, "; ".join(reasons)


class _Child:
    """One rendering child process with ``MUJOCO_GL=backend``, kept for the calls after the first."""

    def __init__(self, backend: str) -> None:
        env = {**os.environ, "MUJOCO_GL": backend}
        env.pop("PYOPENGL_PLATFORM", None)
        self.err = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen([sys.executable, "-m", "rolnn.systems.puppet.render", "--serve"], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.err, text=True)

    def request(self, src: Path, dst: Path, timeout: float) -> str:
        """Render ``src`` into ``dst``: "" when done, else why not."""
        try:
            self.proc.stdin.write(f"{src}\t{dst}\n")
            self.proc.stdin.flush()
        except OSError:
            return self._died()
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            return f"timed out after {timeout:.0f} s"
        line = self.proc.stdout.readline().strip()
        if line == "ok":
            return ""
        return line[len("error "):] if line.startswith("error ") else self._died()

    def _died(self) -> str:
        try:
            rc = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            rc = None
        self.err.seek(0)
        lines = self.err.read().strip().splitlines()
        return lines[-1] if lines else f"the renderer exited ({rc})"

    def close(self) -> None:
        try:
            self.proc.stdin.close()  # the child's loop ends at the end of its input
            self.proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()
        self.err.close()


_CHILDREN: dict[str, _Child] = {}
"""The running rendering children by backend (closed at exit)."""


@atexit.register
def _close_children() -> None:
    for child in _CHILDREN.values():
        child.close()
    _CHILDREN.clear()


def _child(src: str, dst: str, cache: dict | None = None) -> None:
    """Render the states of ``src`` into ``dst`` (``cache``: the models and renderers of earlier requests)."""
    import mujoco

    cache = {} if cache is None else cache
    with np.load(src, allow_pickle=False) as f:
        qpos = f["qpos"]
        spec = json.loads(str(f["spec"]))
    key = json.dumps(spec["params"], sort_keys=True)
    if cache.get("params") != key:  # one scene at a time: the renderers of another are closed
        for r in cache.get("renderers", {}).values():
            r.close()
        cache.update(params=key, model=Puppet(PuppetParams(**spec["params"])).mj_model, renderers={})
    m = cache["model"]
    size = (spec["height"], spec["width"])
    if size not in cache["renderers"]:
        cache["renderers"][size] = mujoco.Renderer(m, *size)
    renderer = cache["renderers"][size]
    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = spec["camera"]["lookat"]
    cam.distance = spec["camera"]["distance"]
    cam.azimuth = spec["camera"]["azimuth"]
    cam.elevation = spec["camera"]["elevation"]
    images = []
    for x in qpos:
        d.qpos[:] = x
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        renderer.update_scene(d, camera=cam)
        images.append(renderer.render().copy())
    np.savez_compressed(dst, images=np.asarray(images, dtype=np.uint8))


def _serve() -> None:
    """The kept child: one ``IN<TAB>OUT`` request per line of stdin, answered ``ok`` or ``error <why>``."""
    cache: dict = {}
    for line in sys.stdin:
        src, dst = line.rstrip("\n").split("\t")
        try:
            _child(src, dst, cache)
            print("ok", flush=True)
        except Exception as exc:  # noqa: BLE001 - the parent reports it and tries the next backend
            print("error " + f"{type(exc).__name__}: {exc}".replace("\n", " "), flush=True)


if __name__ == "__main__":
    if sys.argv[1:] == ["--serve"]:
        _serve()
    else:
        _child(sys.argv[1], sys.argv[2])
