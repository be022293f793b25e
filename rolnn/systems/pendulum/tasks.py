"""Task-space references of the pendulum (App. datasets-models-pendulum): circles for the tip mapped to joint space
by damped least-squares IK, sine blocks in augmented coordinates, and their observed counterparts through h, dh,
d2h (:class:`ObservedReference`, :func:`observed_from_aug`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rolnn.control.references import Reference, RefSample

if TYPE_CHECKING:
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum


class ObservedReference:
    """Maps a reference in augmented coordinates to observed ones:
    q_d = h(a_d), qd_d = dh ad_d, qdd_d = dh add_d + d2h[ad_d, ad_d]."""

    def __init__(self, system: AugmentedPendulum, aug_reference: Reference) -> None:
        self.system = system
        self.aug_reference = aug_reference
        self.n = aug_reference.n

    def __call__(self, t: float) -> RefSample:
        return observed_from_aug(self.system, *self.aug_reference(t))


def circle(t: np.ndarray, centre: np.ndarray, radius: float, frequency: float) -> tuple[np.ndarray, ...]:
    """Task-space circle x(t) = c + r (cos wt, sin wt) with w = 2 pi f, and its derivatives, each (T, 2)."""
    w = 2 * np.pi * frequency
    c, s = np.cos(w * t), np.sin(w * t)
    x = np.asarray(centre, dtype=float) + radius * np.stack([c, s], axis=-1)
    xd = radius * w * np.stack([-s, c], axis=-1)
    xdd = -(w**2) * radius * np.stack([c, s], axis=-1)
    return x, xd, xdd


def dls_ik(system: AugmentedPendulum, x_target: np.ndarray, q_init: np.ndarray, damping: float = 1e-3,
           tol: float = 1e-9, max_iter: int = 200) -> np.ndarray:
    """Damped least-squares IK of the pendulum tip: q <- q + J^T (J J^T + lambda^2 I)^-1 (x_d - x(q)), (3,)."""
    q = np.array(q_init, dtype=float)
    for _ in range(max_iter):
        err = x_target - system.end_effector(q)
        if np.linalg.norm(err) < tol:
            break
        j = system.end_effector_jacobian(q)
        q = q + j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(2), err)
    return q


def wrap_angle(q: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi), same shape."""
    return (np.asarray(q, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def ik_posture(system: AugmentedPendulum, x_target: np.ndarray, n_starts: int = 64, seed: int = 0, tol: float = 1e-9
               ) -> np.ndarray:
    """The IK solution of the pendulum tip closest to the hanging posture q = 0: damped least squares from
    ``n_starts`` start postures (q = 0 and uniform ones in [-pi, pi)^3), each solution wrapped to [-pi, pi), the
    one of least |q| among those that reach ``x_target`` to ``tol``. A single solve from an arbitrary start can
    land several turns away (measured: joint angles of 18 rad for a circle 1.4 m below the pivot), which the
    observation map does not identify with the wrapped posture. (2,) -> (3,)."""
    rng = np.random.default_rng(seed)
    starts = np.vstack([np.zeros(3), rng.uniform(-np.pi, np.pi, (n_starts - 1, 3))])
    best, best_norm = None, np.inf
    for q0 in starts:
        q = wrap_angle(dls_ik(system, x_target, q0, damping=1e-2, tol=tol, max_iter=500))
        q = dls_ik(system, x_target, q, tol=tol)  # polish after wrapping (the tip does not change with 2 pi turns)
        if np.linalg.norm(x_target - system.end_effector(q)) < 1e3 * tol and np.linalg.norm(q) < best_norm:
            best, best_norm = q, float(np.linalg.norm(q))
    if best is None:
        raise ValueError(f"no IK solution reaches the tip target {np.asarray(x_target).tolist()}: is it in reach?")
    return best


def task_space_to_joints(system: AugmentedPendulum, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, q_init: np.ndarray,
                         dt_grid: float | None = 1e-3, posture_gain: float = 0.0
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint-space pendulum reference from a task-space one (App. datasets-models-pendulum): positions by
    damped least-squares IK warm-started along the path, qd = J^+ xd, and qdd = d/dt (J^+ xd), which is the
    paper's J^+ (xdd - Jdot qd) plus a null-space term: for our redundant 3-link arm the paper's formula alone
    is not the derivative of qd (measured: 5 % of the peak acceleration). (T, 3) each.

    ``posture_gain`` k0 > 0 adds the gradient-projection term of redundancy resolution,
    qd = J^+ xd - k0 (I - J^+ J) q, which pulls the arm's self-motion towards the hanging posture q = 0: the
    min-norm motion alone (k0 = 0, the paper's formula) is not cyclic on a closed tip path and drifts (measured:
    a 0.8 Hz circle's joints move by 2-3 rad in 5 s), out of the range the training data cover. qdd is then
    J^+ xdd + (d/dt J^+) xd - k0 (N qd + (dN/dt) q), N = I - J^+ J, still exactly d/dt qd."""
    if not (isinstance(posture_gain, int | float) and math.isfinite(posture_gain) and posture_gain >= 0):
        raise ValueError(f"posture_gain must be a finite number >= 0 (1/s), got {posture_gain!r}")
    n_steps = x.shape[0]
    q = np.empty((n_steps, 3))
    qd = np.empty((n_steps, 3))
    qdd = np.empty((n_steps, 3))
    qk = np.asarray(q_init, dtype=float)
    for k in range(n_steps):
        if k > 0:  # warm start along the min-norm motion, so that the positions integrate qd = J^+ xd
            dt = dt_grid if dt_grid is not None else 1.0
            qk = q[k - 1] + dt * qd[k - 1] + 0.5 * dt**2 * qdd[k - 1]
        qk = dls_ik(system, x[k], qk)
        j = system.end_effector_jacobian(qk)
        gram_inv = np.linalg.inv(j @ j.T)
        jp = j.T @ gram_inv
        null = np.eye(3) - jp @ j
        q[k] = qk
        qd[k] = jp @ xd[k] - posture_gain * (null @ qk)
        jd = system.end_effector_jacobian_dot(qk, qd[k])
        # d/dt J^+ = Jd^T G^-1 - J^+ (Jd J^T + J Jd^T) G^-1 with G = J J^T; then qdd = J^+ xdd + (d/dt J^+) xd
        # equals the paper's J^+ (xdd - Jd qd) plus the null-space term that makes qdd = d/dt qd exactly
        jp_dot = jd.T @ gram_inv - jp @ (jd @ j.T + j @ jd.T) @ gram_inv
        null_dot = -(jp_dot @ j + jp @ jd)
        qdd[k] = jp @ xdd[k] + jp_dot @ xd[k] - posture_gain * (null @ qd[k] + null_dot @ qk)
    return q, qd, qdd


def sine_block(t: np.ndarray, amplitude: np.ndarray, frequency: np.ndarray, phase: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-coordinate sines A sin(2 pi f t + phi) on a time grid and their derivatives, (T, m) each."""
    w = 2 * np.pi * np.asarray(frequency)
    arg = np.outer(t, w) + phase
    return amplitude * np.sin(arg), amplitude * w * np.cos(arg), -amplitude * w**2 * np.sin(arg)


def observed_from_aug(system: AugmentedPendulum, a: np.ndarray, ad: np.ndarray, add: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map a tabulated augmented reference to observed coordinates: h, dh ad, dh add + d2h[ad, ad]."""
    j = system.dh(a)
    qd = (j @ ad[..., None])[..., 0]
    return system.h(a), qd, (j @ add[..., None])[..., 0] + system.d2h(a, ad)
