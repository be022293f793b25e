"""Task-space references of the pendulum (App. datasets-models-pendulum): circles for the tip mapped to joint space
by damped least-squares IK, sine blocks in augmented coordinates, and their observed counterparts through h, dh,
d2h (:class:`ObservedReference`, :func:`observed_from_aug`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rolnn.control.references import Reference, RefSample
from rolnn.systems.pendulum import ik_kernels as ik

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
    """Damped least-squares IK of the pendulum tip: q <- q + J^T (J J^T + lambda^2 I)^-1 (x_d - x(q)), (3,)
    (compiled: :func:`rolnn.systems.pendulum.ik_kernels.dls`)."""
    q = np.array(q_init, dtype=float)
    if q.shape != (3,):
        raise ValueError(f"q_init must have shape (3,), got {q.shape}")
    ik.dls(_lengths(system), _target(x_target), q, float(damping), float(tol), int(max_iter))
    return q


def _lengths(system: AugmentedPendulum) -> np.ndarray:
    return np.ascontiguousarray(system.link_lengths, dtype=np.float64)


def _target(x_target: np.ndarray) -> np.ndarray:
    x = np.ascontiguousarray(x_target, dtype=np.float64)
    if x.shape != (2,) or not np.all(np.isfinite(x)):
        raise ValueError(f"the tip target must be a finite (x, z) of shape (2,), got {x_target!r}")
    return x


def ik_posture(system: AugmentedPendulum, x_target: np.ndarray, n_starts: int = 64, seed: int = 0, tol: float = 1e-9
               ) -> np.ndarray:
    """The IK solution of the pendulum tip closest to the hanging posture q = 0: damped least squares from
    ``n_starts`` start postures (q = 0 and uniform ones in [-pi, pi)^3), each solution wrapped to [-pi, pi), the
    one of least |q| among those that reach ``x_target`` to ``tol``. A single solve from an arbitrary start can
    land several turns away (measured: joint angles of 18 rad for a circle 1.4 m below the pivot), which the
    observation map does not identify with the wrapped posture. (2,) -> (3,)."""
    rng = np.random.default_rng(seed)
    starts = np.vstack([np.zeros(3), rng.uniform(-np.pi, np.pi, (n_starts - 1, 3))])
    best = ik.posture(_lengths(system), _target(x_target), starts, float(tol))
    if not np.all(np.isfinite(best)):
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
    x, xd, xdd = (np.ascontiguousarray(a, dtype=np.float64) for a in (x, xd, xdd))
    if x.ndim != 2 or x.shape[1] != 2 or xd.shape != x.shape or xdd.shape != x.shape:
        raise ValueError(f"x, xd, xdd must have one shape (T, 2), got {x.shape}, {xd.shape}, {xdd.shape}")
    q_init = np.asarray(q_init, dtype=np.float64)
    if q_init.shape != (3,):
        raise ValueError(f"q_init must have shape (3,), got {q_init.shape}")
    n_steps = x.shape[0]
    q, qd, qdd = np.empty((n_steps, 3)), np.empty((n_steps, 3)), np.empty((n_steps, 3))
    # warm start along the min-norm motion, so that the positions integrate qd = J^+ xd
    dt = dt_grid if dt_grid is not None else 1.0
    ik.path(_lengths(system), x, xd, xdd, q_init, float(dt), float(posture_gain), q, qd, qdd)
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
