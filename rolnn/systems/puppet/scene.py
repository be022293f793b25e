"""A simulated stand-in for the paper's plush puppet (Sec. experiments:monkey, App. datasets-models).

The paper used a real robot and camera; we build a MuJoCo scene that every reader can rerun: a control bar
on a ball joint, driven by a commanded angular velocity u = (r_x, r_y, r_z) in the bar (end-effector) frame
through three velocity servos, and a soft articulated rag doll (torso, head, arms, legs, a 3-segment tail;
passive stiffness and damping on every joint, air drag on the torso) hanging from it by 4 strings (spatial
tendons that may go slack). The observation is 117 material points on the body surfaces: q in R^351 (positions),
qd in R^351. Physics needs no GL.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from rolnn.control import Diverged
from rolnn.control.base import controller_output
from rolnn.systems.base import Trajectory


@dataclass(frozen=True)
class PuppetParams:
    """Scene parameters (prototyped in MuJoCo 4.0.1; see the puppet issue)."""

    bar_height: float = 1.4
    bar_mass: float = 2.0
    servo_kv: float = 100.0
    torso_mass: float = 0.12
    head_mass: float = 0.07
    limb_mass: float = 0.022
    tail_mass: float = 0.005
    drag: float = 0.12  # damping of the torso's slide joints (air drag)
    neck_stiffness: float = 0.06
    neck_damping: float = 0.003
    limb_stiffness: float = 0.015
    limb_damping: float = 0.0015
    armature: float = 1e-5
    timestep: float = 0.002
    settle_seconds: float = 6.0
    n_keypoints: int = 117

    def to_dict(self) -> dict:
        return asdict(self)


def _fibonacci_sphere(n: int, radius: float, centre: tuple[float, float, float]) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = math.pi * (1 + 5**0.5) * i
    pts = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    return radius * pts + np.asarray(centre)


def _capsule_points(n: int, p0: np.ndarray, p1: np.ndarray, radius: float) -> np.ndarray:
    """n points on rings around the segment p0 -> p1 (a capsule's side)."""
    axis = p1 - p0
    length = np.linalg.norm(axis)
    u = axis / length
    a = np.cross(u, [1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.cross(u, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    k = np.arange(n)
    s = (k + 0.5) / n
    ang = 2.399963 * k  # golden angle: spread around
    return p0 + np.outer(s * length, u) + radius * (np.outer(np.cos(ang), a) + np.outer(np.sin(ang), b))


class Puppet:
    """The simulated puppet: ``n`` = 351 observed DoFs (117 points x 3; ``n_body``), ``m`` = 3 inputs; with
    ``observe_bar`` 3 points on the control bar follow (``n`` = 360), a deviation from the paper, which observes
    the puppet only."""

    m: int = 3

    BAR_SITES = ("bar_lhand", "bar_rhand", "bar_back")
    """The bar's points appended to q by ``observe_bar=True`` (issue H1: the model sees the wrist's pose)."""

    def __init__(self, params: PuppetParams | None = None, observe_bar: bool = False) -> None:
        self.params = params if params is not None else PuppetParams()
        self.n_points = self.params.n_keypoints
        self.n_body = 3 * self.n_points
        self.observe_bar = bool(observe_bar)
        self.n = self.n_body + (3 * len(self.BAR_SITES) if self.observe_bar else 0)
        self.mj_model = mujoco.MjModel.from_xml_string(self.mjcf())
        sites = [f"kp{i}" for i in range(self.n_points)] + (list(self.BAR_SITES) if self.observe_bar else [])
        self._site_ids = np.array([mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_SITE, s) for s in sites])
        self._site_bodies = self.mj_model.site_bodyid[self._site_ids]
        self._site_roots = self.mj_model.body_rootid[self._site_bodies]
        self._initial: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ scene
    def _keypoint_layout(self) -> dict[str, np.ndarray]:
        """Local keypoint positions per body (117 in all)."""
        layout = {
            "torso": _capsule_points(35, np.array([0, 0, -0.08]), np.array([0, 0, 0.08]), 0.05),
            "head": _fibonacci_sphere(27, 0.06, (0.0, 0.0, 0.06)),
            "larm": _capsule_points(10, np.zeros(3), np.array([0.12, 0, -0.06]), 0.02),
            "rarm": _capsule_points(10, np.zeros(3), np.array([-0.12, 0, -0.06]), 0.02),
            "lleg": _capsule_points(10, np.zeros(3), np.array([0, 0, -0.12]), 0.022),
            "rleg": _capsule_points(10, np.zeros(3), np.array([0, 0, -0.12]), 0.022),
        }
        for k in range(3):
            layout[f"tail{k}"] = _capsule_points(5, np.zeros(3), np.array([0, 0.05, -0.02]), 0.011)
        assert sum(len(v) for v in layout.values()) == self.n_points
        return layout

    def mjcf(self) -> str:
        p = self.params
        layout = self._keypoint_layout()
        counter = iter(range(self.n_points))

        def sites(body: str) -> str:
            return "".join(f'<site name="kp{next(counter)}" pos="{x:.5f} {y:.5f} {z:.5f}" size="0.004" rgba="1 0 0 1"/>'
                           for x, y, z in layout[body])

        limb = (f'stiffness="{p.limb_stiffness}" damping="{p.limb_damping}" armature="{p.armature}"')

        def tail(k: int) -> str:
            inner = tail(k + 1) if k < 2 else ""
            pos = "0 0.05 -0.07" if k == 0 else "0 0.05 -0.02"
            return (f'<body name="tail{k}" pos="{pos}"><joint name="tail{k}" type="ball" {limb}/>'
                    f'<geom type="capsule" fromto="0 0 0 0 0.05 -0.02" size="0.011" mass="{p.tail_mass}" '
                    f'rgba="0.55 0.35 0.2 1"/>{sites(f"tail{k}")}{inner}</body>')

        torso_z = p.bar_height - 0.45
        fur = 'rgba="0.6 0.4 0.25 1"'
        return f"""
<mujoco model="puppet">
  <option timestep="{p.timestep}" integrator="implicitfast" solver="Newton" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1"/>
    <body name="bar" pos="0 0 {p.bar_height}">
      <joint name="bar" type="ball" armature="0.01"/>
      <geom type="box" size="0.28 0.03 0.015" mass="{p.bar_mass}" rgba="0.3 0.3 0.35 1"/>
      <site name="bar_head" pos="0 0 -0.015"/><site name="bar_back" pos="0 0.08 -0.015"/>
      <site name="bar_lhand" pos="0.25 0 -0.015"/><site name="bar_rhand" pos="-0.25 0 -0.015"/>
    </body>
    <body name="torso" pos="0 0 {torso_z:.4f}">
      <joint name="tx" type="slide" axis="1 0 0" damping="{p.drag}" armature="{p.armature}"/>
      <joint name="ty" type="slide" axis="0 1 0" damping="{p.drag}" armature="{p.armature}"/>
      <joint name="tz" type="slide" axis="0 0 1" damping="{p.drag}" armature="{p.armature}"/>
      <joint name="trot" type="ball" damping="{p.drag * 0.05}" armature="{p.armature}"/>
      <geom type="capsule" fromto="0 0 -0.08 0 0 0.08" size="0.05" mass="{p.torso_mass}" {fur}/>
      <site name="back" pos="0 0.05 0.04"/>
      {sites("torso")}
      <body name="head" pos="0 0 0.13">
        <joint name="neck" type="ball" pos="0 0 -0.03" stiffness="{p.neck_stiffness}" damping="{p.neck_damping}"
               armature="{p.armature}"/>
        <geom type="sphere" pos="0 0 0.06" size="0.06" mass="{p.head_mass}" {fur}/>
        <site name="head_top" pos="0 0 0.12"/>
        {sites("head")}
      </body>
      <body name="larm" pos="0.06 0 0.06"><joint name="lshoulder" type="ball" {limb}/>
        <geom type="capsule" fromto="0 0 0 0.12 0 -0.06" size="0.02" mass="{p.limb_mass}" {fur}/>
        <site name="lhand" pos="0.12 0 -0.06"/>{sites("larm")}</body>
      <body name="rarm" pos="-0.06 0 0.06"><joint name="rshoulder" type="ball" {limb}/>
        <geom type="capsule" fromto="0 0 0 -0.12 0 -0.06" size="0.02" mass="{p.limb_mass}" {fur}/>
        <site name="rhand" pos="-0.12 0 -0.06"/>{sites("rarm")}</body>
      <body name="lleg" pos="0.03 0 -0.1"><joint name="lhip" type="ball" {limb}/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.12" size="0.022" mass="{p.limb_mass}" {fur}/>{sites("lleg")}</body>
      <body name="rleg" pos="-0.03 0 -0.1"><joint name="rhip" type="ball" {limb}/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.12" size="0.022" mass="{p.limb_mass}" {fur}/>{sites("rleg")}</body>
      {tail(0)}
    </body>
  </worldbody>
  <tendon>
    <spatial name="s_head" limited="true" range="0 {p.bar_height - torso_z - 0.25:.4f}" width="0.002">
      <site site="bar_head"/><site site="head_top"/></spatial>
    <spatial name="s_back" limited="true" range="0 0.42" width="0.002">
      <site site="bar_back"/><site site="back"/></spatial>
    <spatial name="s_lhand" limited="true" range="0 0.52" width="0.002">
      <site site="bar_lhand"/><site site="lhand"/></spatial>
    <spatial name="s_rhand" limited="true" range="0 0.52" width="0.002">
      <site site="bar_rhand"/><site site="rhand"/></spatial>
  </tendon>
  <actuator>
    <velocity name="rx" joint="bar" kv="{p.servo_kv}" gear="1 0 0"/>
    <velocity name="ry" joint="bar" kv="{p.servo_kv}" gear="0 1 0"/>
    <velocity name="rz" joint="bar" kv="{p.servo_kv}" gear="0 0 1"/>
  </actuator>
</mujoco>"""

    # ------------------------------------------------------------------ state and observation
    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """qpos, qvel after settling ``settle_seconds`` with the bar held still (cached)."""
        if self._initial is None:
            d = mujoco.MjData(self.mj_model)
            mujoco.mj_forward(self.mj_model, d)
            for _ in range(int(round(self.params.settle_seconds / self.params.timestep))):
                d.ctrl[:] = 0.0
                mujoco.mj_step(self.mj_model, d)
            self._initial = (d.qpos.copy(), np.zeros_like(d.qvel))
        return self._initial[0].copy(), self._initial[1].copy()

    def observe(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """q (n,) = the 117 keypoints (351 coordinates; with ``observe_bar`` then the 3 bar points, 360), qd (n,)
        their velocities (world frame).

        The velocities are those of ``mj_objectVelocity`` (world frame) for all sites at once: each site's body's
        spatial velocity ``cvel`` (about the subtree centre of mass of its tree's root) moved to the site,
        v = v_com - (p_site - c) x omega (one site at a time took ~0.25 ms a step, most of the closed loop)."""
        sites = self._site_ids
        q = data.site_xpos[sites]
        bodies = self._site_bodies
        cvel = data.cvel[bodies]
        dif = q - data.subtree_com[self._site_roots]
        w = cvel[:, :3]
        qd = cvel[:, 3:].copy()  # minus (p_site - c) x omega, written out: np.cross's axis handling cost 5x more
        qd[:, 0] -= dif[:, 1] * w[:, 2] - dif[:, 2] * w[:, 1]
        qd[:, 1] -= dif[:, 2] * w[:, 0] - dif[:, 0] * w[:, 2]
        qd[:, 2] -= dif[:, 0] * w[:, 1] - dif[:, 1] * w[:, 0]
        return q.reshape(-1).copy(), qd.reshape(-1)

    def observe_state(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """q, qd (n,) of a MuJoCo state (qpos (nq,), qvel (nv,), default at rest)."""
        d = mujoco.MjData(self.mj_model)
        d.qpos[:] = qpos
        d.qvel[:] = 0.0 if qvel is None else qvel
        mujoco.mj_forward(self.mj_model, d)
        return self.observe(d)

    def keypoints(self, data: mujoco.MjData) -> np.ndarray:
        """The 117 tracked points of the puppet's body, (117, 3)."""
        return data.site_xpos[self._site_ids[: self.n_points]].copy()

    # ------------------------------------------------------------------ simulation
    def simulate(self, controller, duration: float, record_every: int = 1,
                 initial: tuple[np.ndarray, np.ndarray] | None = None, record_qpos: bool = False) -> Trajectory:
        """Run from ``initial`` = (qpos, qvel) (default: the settled initial state); ``controller(t, q, qd) -> u``
        (3,) bar angular velocity in the bar frame [rad/s], held over each physics step. Samples every
        ``record_every`` steps; ``tau`` holds u. ``record_qpos`` adds the MuJoCo state to ``meta["qpos"]``,
        ``meta["qvel"]`` (for rendering; the last entry is the state after the final step)."""
        dt = self.params.timestep
        if not (isinstance(duration, int | float) and math.isfinite(duration) and duration >= dt):
            raise ValueError(f"duration must be a finite number of seconds >= one physics step ({dt} s), "
                             f"got {duration}")
        if not (isinstance(record_every, int) and record_every >= 1):
            raise ValueError(f"record_every must be a positive int, got {record_every!r}")
        m = self.mj_model
        d = mujoco.MjData(m)
        qpos0, qvel0 = self.initial_state() if initial is None else initial
        if np.shape(qpos0) != (m.nq,) or np.shape(qvel0) != (m.nv,):
            raise ValueError(f"initial must be (qpos ({m.nq},), qvel ({m.nv},)); got shapes "
                             f"{np.shape(qpos0)}, {np.shape(qvel0)}")
        if not (np.all(np.isfinite(qpos0)) and np.all(np.isfinite(qvel0))):
            raise ValueError("the initial state (qpos, qvel) contains NaN or Inf; pass a finite state, e.g. "
                             "Puppet.initial_state()")
        d.qpos[:], d.qvel[:] = qpos0, qvel0
        mujoco.mj_forward(m, d)
        bad0 = _bad_state_warnings(d)
        n_steps = int(round(duration / dt))
        ts, qs, qds, us = [], [], [], []
        qpos, qvel = [], []
        for k in range(n_steps):
            t = k * dt
            q, qd = self.observe(d)
            u = controller_output(controller(t, q, qd), 3, t)
            if k % record_every == 0:
                ts.append(t)
                qs.append(q)
                qds.append(qd)
                us.append(u)
                if record_qpos:
                    qpos.append(d.qpos.copy())
                    qvel.append(d.qvel.copy())
            d.ctrl[:] = u
            mujoco.mj_step(m, d)
            # MuJoCo resets the state (and warns) on a bad acceleration instead of returning NaN: check both
            if _bad_state_warnings(d) != bad0 or not np.all(np.isfinite(d.qacc)):
                raise Diverged(f"puppet simulation diverged at t = {t:.3f} s (MuJoCo found a bad "
                                         f"position, velocity or acceleration); last command u = {u}")
        t_arr = np.asarray(ts)
        qd_arr = np.asarray(qds)
        qdd = np.gradient(qd_arr, t_arr, axis=0) if len(ts) > 1 else np.zeros_like(qd_arr)
        meta = {"system": "puppet", "record_every": record_every}
        if record_qpos:
            meta["qpos"] = np.asarray(qpos + [d.qpos.copy()])
            meta["qvel"] = np.asarray(qvel + [d.qvel.copy()])
        return Trajectory(t=t_arr, q=np.asarray(qs), qd=qd_arr, qdd=qdd, tau=np.asarray(us), meta=meta)


_BAD_STATE = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)


def _bad_state_warnings(d: mujoco.MjData) -> int:
    return sum(int(d.warning[w].number) for w in _BAD_STATE)


# ----------------------------------------------------------------------------- commands (App. datasets-models)
DIRECTIONS = np.array([[1, 1, 0], [0, 1, 1], [1, 0, 1]], dtype=float) / math.sqrt(2.0)  # eq. actuationprofiles


def speed_profile(j: int, t: np.ndarray, amplitude: float = 0.75, period: float = 4.0) -> np.ndarray:
    """Our six periodic speed profiles s_j(t) [rad/s] (the paper shows but does not define them):
    0-2 cosine-shaped (1 - cos, a full cosine, a double-frequency cosine), 3-5 gated square waves (positive
    pulses, alternating pulses, short bursts)."""
    w = 2 * math.pi / period
    t = np.asarray(t, dtype=float)
    if j == 0:
        return amplitude * 0.5 * (1 - np.cos(w * t))
    if j == 1:
        return amplitude * np.sin(w * t)
    if j == 2:
        return amplitude * np.sin(2 * w * t) * np.exp(-0.1 * t)
    phase = (t % period) / period
    if j == 3:
        return amplitude * ((phase > 0.1) & (phase < 0.4)).astype(float)
    if j == 4:
        return amplitude * (((phase > 0.05) & (phase < 0.3)).astype(float) - ((phase > 0.55) & (phase < 0.8)))
    if j == 5:
        return 1.2 * amplitude * ((phase % 0.5 > 0.1) & (phase % 0.5 < 0.2)).astype(float)
    raise ValueError(f"speed profile index must be 0..5, got {j}")


def command(direction: int, profile: int) -> callable:
    """u(t) = s_j(t) V_i as a controller (ignores the state)."""
    v = DIRECTIONS[direction]

    def ctrl(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return float(speed_profile(profile, np.array([t]))[0]) * v

    return ctrl
