"""Compiled (numba) kernels of the pendulum tip's inverse kinematics (App. datasets-models-pendulum): the
planar 3-link tip x(q), its Jacobian J(q) and dJ/dt, damped least squares and the warm-started path of
:func:`rolnn.systems.pendulum.tasks.task_space_to_joints`, in closed form for the 3-link arm.

The same formulas as :meth:`rolnn.systems.pendulum.mechanics.AugmentedPendulum.end_effector` (absolute link
angles theta = T q with T the lower-triangular ones, x = sum_i l_i (sin theta_i, -cos theta_i)) and the numpy
code they replace, which the tests compare against; one IK step is ~100x cheaper than its numpy form (measured:
a 5 s circle at 1 kHz mapped in ~1 s with numpy, the kernel ~10 ms). Compiled on first use and cached next to
this file (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _thetas(q: np.ndarray) -> tuple[float, float, float]:
    t1 = q[0]
    t2 = t1 + q[1]
    return t1, t2, t2 + q[2]


@njit(cache=True)
def tip(lengths: np.ndarray, q: np.ndarray, out: np.ndarray) -> None:
    """out (2,) = the tip (x, z) at q (3,)."""
    t1, t2, t3 = _thetas(q)
    out[0] = lengths[0] * math.sin(t1) + lengths[1] * math.sin(t2) + lengths[2] * math.sin(t3)
    out[1] = -(lengths[0] * math.cos(t1) + lengths[1] * math.cos(t2) + lengths[2] * math.cos(t3))


@njit(cache=True)
def jacobian(lengths: np.ndarray, q: np.ndarray, out: np.ndarray) -> None:
    """out (2, 3) = d tip / d q at q (3,): column j sums the absolute-angle columns i >= j."""
    t = _thetas(q)
    acc0, acc1 = 0.0, 0.0
    for i in range(2, -1, -1):
        acc0 += lengths[i] * math.cos(t[i])
        acc1 += lengths[i] * math.sin(t[i])
        out[0, i] = acc0
        out[1, i] = acc1


@njit(cache=True)
def jacobian_dot(lengths: np.ndarray, q: np.ndarray, qd: np.ndarray, out: np.ndarray) -> None:
    """out (2, 3) = dJ/dt along qd (3,) at q (3,)."""
    t = _thetas(q)
    td = (qd[0], qd[0] + qd[1], qd[0] + qd[1] + qd[2])
    acc0, acc1 = 0.0, 0.0
    for i in range(2, -1, -1):
        acc0 -= lengths[i] * math.sin(t[i]) * td[i]
        acc1 += lengths[i] * math.cos(t[i]) * td[i]
        out[0, i] = acc0
        out[1, i] = acc1


@njit(cache=True)
def dls(lengths: np.ndarray, x_target: np.ndarray, q: np.ndarray, damping: float, tol: float, max_iter: int
        ) -> None:
    """Damped least squares in place on q (3,): q <- q + J^T (J J^T + lambda^2 I)^-1 (x_d - x(q)) until
    |x_d - x(q)| < tol or ``max_iter`` steps."""
    x = np.empty(2)
    j = np.empty((2, 3))
    lam2 = damping * damping
    for _ in range(max_iter):
        tip(lengths, q, x)
        e0, e1 = x_target[0] - x[0], x_target[1] - x[1]
        if math.sqrt(e0 * e0 + e1 * e1) < tol:
            break
        jacobian(lengths, q, j)
        a00 = j[0, 0] * j[0, 0] + j[0, 1] * j[0, 1] + j[0, 2] * j[0, 2] + lam2
        a01 = j[0, 0] * j[1, 0] + j[0, 1] * j[1, 1] + j[0, 2] * j[1, 2]
        a11 = j[1, 0] * j[1, 0] + j[1, 1] * j[1, 1] + j[1, 2] * j[1, 2] + lam2
        det = a00 * a11 - a01 * a01
        y0 = (a11 * e0 - a01 * e1) / det
        y1 = (a00 * e1 - a01 * e0) / det
        for k in range(3):
            q[k] += j[0, k] * y0 + j[1, k] * y1


@njit(cache=True)
def wrap(q: np.ndarray) -> None:
    """Angles wrapped to [-pi, pi) in place."""
    two_pi = 2.0 * math.pi
    for k in range(q.shape[0]):
        q[k] = (q[k] + math.pi) - two_pi * math.floor((q[k] + math.pi) / two_pi) - math.pi


@njit(cache=True)
def posture(lengths: np.ndarray, x_target: np.ndarray, starts: np.ndarray, tol: float) -> np.ndarray:
    """The least-norm wrapped solution over the start postures ``starts`` (k, 3) (NaN if none reaches the target
    to 1e3 tol): per start a coarse solve (damping 1e-2, 500 steps), wrapping, a polish (1e-3, 200 steps)."""
    best = np.full(3, np.nan)
    best_norm = np.inf
    x = np.empty(2)
    q = np.empty(3)
    for s in range(starts.shape[0]):
        q[:] = starts[s]
        dls(lengths, x_target, q, 1e-2, tol, 500)
        wrap(q)
        dls(lengths, x_target, q, 1e-3, tol, 200)
        tip(lengths, q, x)
        miss = math.sqrt((x_target[0] - x[0]) ** 2 + (x_target[1] - x[1]) ** 2)
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
        if miss < 1e3 * tol and norm < best_norm:
            best[:] = q
            best_norm = norm
    return best


@njit(cache=True)
def path(lengths: np.ndarray, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, q_init: np.ndarray, dt: float,
         posture_gain: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
    """The joint path of task_space_to_joints, into q, qd, qdd (T, 3) each: per step a warm-started DLS solve
    (1e-3, tol 1e-9, 200 steps), qd = J^+ xd - k0 N q and qdd = J^+ xdd + (d/dt J^+) xd - k0 (N qd + dN/dt q),
    with J^+ = J^T G^-1, G = J J^T, N = I - J^+ J."""
    j = np.empty((2, 3))
    jd = np.empty((2, 3))
    jp = np.empty((3, 2))
    jp_dot = np.empty((3, 2))
    null = np.empty((3, 3))
    null_dot = np.empty((3, 3))
    qk = q_init.copy()
    for k in range(x.shape[0]):
        if k > 0:
            for i in range(3):
                qk[i] = q[k - 1, i] + dt * qd[k - 1, i] + 0.5 * dt * dt * qdd[k - 1, i]
        dls(lengths, x[k], qk, 1e-3, 1e-9, 200)
        jacobian(lengths, qk, j)
        g00 = j[0, 0] * j[0, 0] + j[0, 1] * j[0, 1] + j[0, 2] * j[0, 2]
        g01 = j[0, 0] * j[1, 0] + j[0, 1] * j[1, 1] + j[0, 2] * j[1, 2]
        g11 = j[1, 0] * j[1, 0] + j[1, 1] * j[1, 1] + j[1, 2] * j[1, 2]
        det = g00 * g11 - g01 * g01
        i00, i01, i11 = g11 / det, -g01 / det, g00 / det
        for i in range(3):
            jp[i, 0] = j[0, i] * i00 + j[1, i] * i01
            jp[i, 1] = j[0, i] * i01 + j[1, i] * i11
        for a in range(3):
            for b in range(3):
                null[a, b] = (1.0 if a == b else 0.0) - (jp[a, 0] * j[0, b] + jp[a, 1] * j[1, b])
        for i in range(3):
            q[k, i] = qk[i]
        for i in range(3):
            s = jp[i, 0] * xd[k, 0] + jp[i, 1] * xd[k, 1]
            for b in range(3):
                s -= posture_gain * null[i, b] * qk[b]
            qd[k, i] = s
        jacobian_dot(lengths, qk, qd[k], jd)
        # d/dt J^+ = Jd^T G^-1 - J^+ (Jd J^T + J Jd^T) G^-1
        h00 = 2.0 * (jd[0, 0] * j[0, 0] + jd[0, 1] * j[0, 1] + jd[0, 2] * j[0, 2])
        h11 = 2.0 * (jd[1, 0] * j[1, 0] + jd[1, 1] * j[1, 1] + jd[1, 2] * j[1, 2])
        h01 = (jd[0, 0] * j[1, 0] + jd[0, 1] * j[1, 1] + jd[0, 2] * j[1, 2]
               + j[0, 0] * jd[1, 0] + j[0, 1] * jd[1, 1] + j[0, 2] * jd[1, 2])
        # hg = H G^-1 (H symmetric: Jd J^T + J Jd^T)
        hg00 = h00 * i00 + h01 * i01
        hg01 = h00 * i01 + h01 * i11
        hg10 = h01 * i00 + h11 * i01
        hg11 = h01 * i01 + h11 * i11
        for i in range(3):
            jp_dot[i, 0] = (jd[0, i] * i00 + jd[1, i] * i01) - (jp[i, 0] * hg00 + jp[i, 1] * hg10)
            jp_dot[i, 1] = (jd[0, i] * i01 + jd[1, i] * i11) - (jp[i, 0] * hg01 + jp[i, 1] * hg11)
        for a in range(3):
            for b in range(3):
                null_dot[a, b] = -(jp_dot[a, 0] * j[0, b] + jp_dot[a, 1] * j[1, b]
                                   + jp[a, 0] * jd[0, b] + jp[a, 1] * jd[1, b])
        for i in range(3):
            s = jp[i, 0] * xdd[k, 0] + jp[i, 1] * xdd[k, 1] + jp_dot[i, 0] * xd[k, 0] + jp_dot[i, 1] * xd[k, 1]
            for b in range(3):
                s -= posture_gain * (null[i, b] * qd[k, b] + null_dot[i, b] * qk[b])
            qdd[k, i] = s
