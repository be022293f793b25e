"""A planar 2-link pendulum observed in R^4: the toy system's mechanics and simulator.

Physical coordinates ``p = (p1, p2)``: p1 the angle of link 1 from the downward vertical, p2 the angle of link 2
relative to link 1; point masses ``m1, m2`` at the ends of massless links ``l1, l2``, gravity, viscous joint
damping ``D = diag(damping)``. With ``c2 = cos p2`` and ``s2 = sin p2``:

    M(p) = [[(m1 + m2) l1^2 + m2 l2^2 + 2 m2 l1 l2 c2,  m2 l2^2 + m2 l1 l2 c2],
            [m2 l2^2 + m2 l1 l2 c2,                    m2 l2^2]]
    C(p, pd) = m2 l1 l2 s2 [[-pd2, -(pd1 + pd2)], [pd1, 0]]      (Christoffel symbols: Mdot - 2C is skew)
    V(p) = -(m1 + m2) g l1 cos p1 - m2 g l2 cos(p1 + p2),   g(p) = dV/dp

The robot observes ``y = h(p) = (p1, p2, 0.3 sin p1 + 0.2 p2, 0.2 p1 cos p2)``, a smooth embedding of the
configuration space as a 2-D submanifold of R^4 (the first two coordinates are p, so h is injective and
``P = [I 0]`` is its left inverse), and applies a generalized force ``tau`` (4,) in y-coordinates, which acts on
the pendulum as ``dh(p)^T tau`` (its pullback: the same virtual work, tau . dy = (dh^T tau) . dp).

Everything is float64 numpy; ``h``, ``dh``, ``d2h``, the energy and the matrices broadcast over leading batch
dimensions, and the simulator integrates the physical state by explicit RK4, the force held over each step.
"""

from __future__ import annotations

import math

import numpy as np

from rolnn.control import Diverged
from rolnn.control.base import Controller, as_state, controller_output
from rolnn.core.training import TrainSettings
from rolnn.systems.base import Trajectory

DT: float = TrainSettings().dt
"""The integration step: the training step of :class:`rolnn.core.training.TrainSettings` (1 ms)."""

A3, B3, A4 = 0.3, 0.2, 0.2
"""The coefficients of the observed coordinates y3 = A3 sin p1 + B3 p2 and y4 = A4 p1 cos p2."""


class ToyPendulum:
    """The 2-link pendulum in R^4: the :class:`rolnn.systems.base.System` protocol with n = m = 4 (a generalized
    force on every observed coordinate). ``damping=0`` makes it conservative."""

    n: int = 4
    m: int = 4
    n_phys: int = 2

    def __init__(self, masses: tuple[float, float] = (1.0, 0.8), lengths: tuple[float, float] = (0.5, 0.4),
                 damping: float = 0.05, gravity: float = 9.81) -> None:
        self.m1, self.m2 = (float(x) for x in masses)
        self.l1, self.l2 = (float(x) for x in lengths)
        self.b = float(damping)
        self.gravity = float(gravity)
        if min(self.m1, self.m2, self.l1, self.l2) <= 0 or self.b < 0:
            raise ValueError("masses and lengths must be > 0 and damping >= 0")
        m1, m2, l1, l2 = self.m1, self.m2, self.l1, self.l2
        self._a = (m1 + m2) * l1**2 + m2 * l2**2  # M11 = a + 2 c cos p2, M12 = e + c cos p2, M22 = e
        self._c = m2 * l1 * l2
        self._e = m2 * l2**2
        self._g1 = (m1 + m2) * self.gravity * l1
        self._g2 = m2 * self.gravity * l2

    # ------------------------------------------------------------------ observation
    def h(self, p: np.ndarray) -> np.ndarray:
        """y = h(p), (..., 2) -> (..., 4)."""
        p1, p2 = p[..., 0], p[..., 1]
        return np.stack([p1, p2, A3 * np.sin(p1) + B3 * p2, A4 * p1 * np.cos(p2)], axis=-1)

    def dh(self, p: np.ndarray) -> np.ndarray:
        """The Jacobian dh(p), (..., 2) -> (..., 4, 2)."""
        p1, p2 = p[..., 0], p[..., 1]
        one, zero = np.ones_like(p1), np.zeros_like(p1)
        rows = [[one, zero], [zero, one], [A3 * np.cos(p1), B3 * one], [A4 * np.cos(p2), -A4 * p1 * np.sin(p2)]]
        return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)

    def d2h(self, p: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The second derivative d2h(p)[v, w] (symmetric), (..., 4)."""
        p1, p2 = p[..., 0], p[..., 1]
        v1, v2, w1, w2 = v[..., 0], v[..., 1], w[..., 0], w[..., 1]
        zero = np.zeros_like(p1 * v1)
        y4 = -A4 * np.sin(p2) * (v1 * w2 + v2 * w1) - A4 * p1 * np.cos(p2) * v2 * w2
        return np.stack([zero, zero, -A3 * np.sin(p1) * v1 * w1, y4], axis=-1)

    def from_phys(self, p: np.ndarray, pd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The observed state (y, yd) = (h(p), dh(p) pd)."""
        return self.h(p), (self.dh(p) @ pd[..., None])[..., 0]

    def to_phys(self, y: np.ndarray, yd: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
        """The physical state of an observed one, (p, pd) = (P y, P yd); ValueError if (y, yd) is not a state of
        the observed manifold (off h(R^2) or its tangent space by more than ``tol``)."""
        p, pd = y[..., :2], yd[..., :2]
        yy, yyd = self.from_phys(p, pd)
        off = max(float(np.abs(yy - y).max()), float(np.abs(yyd - yd).max()))
        if off > tol * (1.0 + float(np.abs(y).max()) + float(np.abs(yd).max())):
            raise ValueError(f"(y, yd) is not a state of the observed manifold y = h(p) (off by {off:.3g})")
        return p, pd

    # ------------------------------------------------------------------ physical dynamics
    def mass_matrix_phys(self, p: np.ndarray) -> np.ndarray:
        c2 = np.cos(p[..., 1])
        m11 = self._a + 2 * self._c * c2
        m12 = self._e + self._c * c2
        m22 = np.full_like(c2, self._e)
        return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)

    def coriolis_phys(self, p: np.ndarray, pd: np.ndarray) -> np.ndarray:
        k = self._c * np.sin(p[..., 1])
        v1, v2 = pd[..., 0], pd[..., 1]
        return np.stack([np.stack([-k * v2, -k * (v1 + v2)], -1), np.stack([k * v1, np.zeros_like(k)], -1)], -2)

    def gravity_phys(self, p: np.ndarray) -> np.ndarray:
        s12 = np.sin(p[..., 0] + p[..., 1])
        return np.stack([self._g1 * np.sin(p[..., 0]) + self._g2 * s12, self._g2 * s12], axis=-1)

    def potential_phys(self, p: np.ndarray) -> np.ndarray:
        return -self._g1 * np.cos(p[..., 0]) - self._g2 * np.cos(p[..., 0] + p[..., 1])

    def energy_phys(self, p: np.ndarray, pd: np.ndarray) -> np.ndarray:
        """E = pd^T M(p) pd / 2 + V(p)."""
        kinetic = 0.5 * np.einsum("...i,...ij,...j->...", pd, self.mass_matrix_phys(p), pd)
        return kinetic + self.potential_phys(p)

    def _acceleration(self, p1: float, p2: float, v1: float, v2: float, f1: float, f2: float) -> tuple[float, float]:
        """pdd = M^-1 (f - C pd - D pd - g) for one state (scalar arithmetic: the simulator's hot path)."""
        c2, s2 = math.cos(p2), math.sin(p2)
        m11, m12, m22 = self._a + 2 * self._c * c2, self._e + self._c * c2, self._e
        k = self._c * s2
        s12 = math.sin(p1 + p2)
        r1 = f1 + k * (2 * v1 * v2 + v2 * v2) - self.b * v1 - self._g1 * math.sin(p1) - self._g2 * s12
        r2 = f2 - k * v1 * v1 - self.b * v2 - self._g2 * s12
        det = m11 * m22 - m12 * m12
        return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def _rk4(self, p1: float, p2: float, v1: float, v2: float, f1: float, f2: float,
             dt: float) -> tuple[float, float, float, float]:
        acc = self._acceleration
        a1, a2 = acc(p1, p2, v1, v2, f1, f2)
        h = 0.5 * dt
        b1, b2 = acc(p1 + h * v1, p2 + h * v2, v1 + h * a1, v2 + h * a2, f1, f2)
        c1, c2 = acc(p1 + h * (v1 + h * a1), p2 + h * (v2 + h * a2), v1 + h * b1, v2 + h * b2, f1, f2)
        w1, w2 = v1 + h * b1, v2 + h * b2
        u1, u2 = v1 + dt * c1, v2 + dt * c2
        d1, d2 = acc(p1 + dt * w1, p2 + dt * w2, u1, u2, f1, f2)
        s = dt / 6.0
        return (p1 + s * (v1 + 2 * (v1 + h * a1) + 2 * w1 + u1), p2 + s * (v2 + 2 * (v2 + h * a2) + 2 * w2 + u2),
                v1 + s * (a1 + 2 * b1 + 2 * c1 + d1), v2 + s * (a2 + 2 * b2 + 2 * c2 + d2))

    # ------------------------------------------------------------------ observed quantities
    def energy(self, y: np.ndarray, yd: np.ndarray) -> np.ndarray:
        """The energy of an observed state (coordinate invariant: that of its physical state)."""
        return self.energy_phys(y[..., :2], yd[..., :2])

    def damping(self, y: np.ndarray) -> np.ndarray:
        """A damping matrix in y-coordinates, P^T D P (4 x 4), with the dissipation yd^T D_y yd = pd^T D pd of
        every tangent vector yd = dh pd (the left inverse P = [I 0] reads pd off yd)."""
        d = np.zeros((*np.shape(y)[:-1], 4, 4))
        d[..., 0, 0] = d[..., 1, 1] = self.b
        return d

    # ------------------------------------------------------------------ the System protocol
    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The default observed initial state: the pendulum at p = (0.6, -0.4) rad, at rest."""
        return self.from_phys(np.array([0.6, -0.4]), np.zeros(2))

    def simulate(self, controller: Controller | None = None, duration: float = 1.0,
                 initial: tuple[np.ndarray, np.ndarray] | None = None, dt: float = DT) -> Trajectory:
        """Run ``controller(t, y, yd) -> tau`` (4,) (None: unforced) from the observed state ``initial``
        (default :meth:`initial_state`) for ``duration`` s: ``round(duration / dt)`` samples in y-coordinates,
        the physical run alongside (``q_aug``, ``qd_aug``, ``qdd_aug``). The force acts as dh(p_k)^T tau_k,
        held over [t_k, t_k + dt); ``qdd`` at t_k is the acceleration under it."""
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration}")
        if not (math.isfinite(dt) and 0 < dt <= 0.01):
            raise ValueError(f"dt must lie in (0, 0.01] s, got {dt}")
        y0, yd0 = initial if initial is not None else self.initial_state()
        p, pd = self.to_phys(as_state(y0, self.n, "q0", batch=False), as_state(yd0, self.n, "qd0", batch=False))
        p1, p2, v1, v2 = (float(x) for x in (*p, *pd))
        n_steps = max(1, int(round(duration / dt)))
        ps, pds, pdds = np.empty((n_steps, 2)), np.empty((n_steps, 2)), np.empty((n_steps, 2))
        taus = np.zeros((n_steps, self.n))
        for k in range(n_steps):
            if not math.isfinite(p1 + p2 + v1 + v2) or abs(v1) + abs(v2) > 1e6:
                raise Diverged(f"simulation diverged at t = {k * dt:.4f} s (state {p1}, {p2}, {v1}, {v2})")
            ps[k] = p1, p2
            pds[k] = v1, v2
            f1 = f2 = 0.0
            if controller is not None:
                pk, vk = ps[k], pds[k]
                jac = self.dh(pk)
                tau = controller_output(controller(k * dt, self.h(pk), jac @ vk), self.n, k * dt)
                taus[k] = tau
                f1, f2 = (float(x) for x in tau @ jac)
            pdds[k] = self._acceleration(p1, p2, v1, v2, f1, f2)
            p1, p2, v1, v2 = self._rk4(p1, p2, v1, v2, f1, f2, dt)
        y, yd = self.from_phys(ps, pds)
        ydd = (self.dh(ps) @ pdds[..., None])[..., 0] + self.d2h(ps, pds, pds)
        return Trajectory(t=np.arange(n_steps) * dt, q=y, qd=yd, qdd=ydd, tau=taus, q_aug=ps, qd_aug=pds,
                          qdd_aug=pdds, meta={"system": "toy"})
