"""The observation map of the augmented pendulum (DESIGN section 3): q = h(q_aug) = R (y_pend, y_mesh) with
y_pend = q_pend + (eps / 2) sin(3 S q_pend) (a nonlinear chart of the pendulum block) and y_mesh = q_mesh +
coupling tanh(W q_pend) (0 for the ``paper`` variant: block-diagonal h), its closed-form inverse, Jacobian, second
derivative and the maps between observed and augmented states."""

from __future__ import annotations

import math

import numpy as np

from rolnn.control.base import as_state
from rolnn.systems.pendulum.config import PendulumParams

_S = np.eye(3, k=-1)  # shift: (S p)_i = p_{i-1}


def random_rotation(rng: np.random.Generator, n: int) -> np.ndarray:
    """A Haar-random element of SO(n)."""
    a = rng.standard_normal((n, n))
    qm, r = np.linalg.qr(a)
    qm = qm * np.sign(np.diag(r))
    if np.linalg.det(qm) < 0:
        qm[:, 0] = -qm[:, 0]
    return qm


def transpose(a: np.ndarray) -> np.ndarray:
    return np.swapaxes(a, -1, -2)


def mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product (..., n, m) x (..., m) -> (..., n)."""
    return (a @ v[..., None])[..., 0]


class ObservationMap:
    """q = h(q_aug) for 15 coordinates (3 pendulum angles, 12 mesh displacements), from ``params``'s chart
    amplitude ``eps``, ``coupling`` and the random W (12 x 3) and rotation R drawn from ``map_seed``."""

    n: int = 15
    n_mesh: int = 12

    def __init__(self, params: PendulumParams) -> None:
        rng = np.random.default_rng(params.map_seed)
        self.W = rng.standard_normal((self.n_mesh, 3)) / math.sqrt(3.0)
        if params.full_rotation:
            self.R = random_rotation(rng, self.n)
        else:
            self.R = np.eye(self.n)
            self.R[3:, 3:] = random_rotation(rng, self.n_mesh)
        self.eps = float(params.eps)
        self.coupling = float(params.coupling)
        self._eye_mesh = np.eye(self.n_mesh)

    def _check_aug(self, q_aug: object, name: str = "q_aug") -> np.ndarray:
        return as_state(q_aug, self.n, name)

    def h(self, q_aug: np.ndarray) -> np.ndarray:
        """Observation map q = h(q_aug), (..., 15) -> (..., 15)."""
        a = self._check_aug(q_aug)
        return self._h(a)

    def _h(self, a: np.ndarray) -> np.ndarray:
        p = a[..., :3]
        y_p = p + 0.5 * self.eps * np.sin(3.0 * (p @ _S.T))
        y_ms = a[..., 3:] + self.coupling * np.tanh(p @ self.W.T)
        return np.concatenate([y_p, y_ms], axis=-1) @ self.R.T

    def h_inv(self, q: np.ndarray) -> np.ndarray:
        """Closed-form inverse q_aug = h^-1(q), (..., 15) -> (..., 15)."""
        y = as_state(q, self.n, "q") @ self.R
        half = 0.5 * self.eps
        p1 = y[..., 0]
        p2 = y[..., 1] - half * np.sin(3.0 * p1)
        p3 = y[..., 2] - half * np.sin(3.0 * p2)
        p = np.stack([p1, p2, p3], axis=-1)
        m = y[..., 3:] - self.coupling * np.tanh(p @ self.W.T)
        return np.concatenate([p, m], axis=-1)

    def dh(self, q_aug: np.ndarray) -> np.ndarray:
        """Jacobian dh/dq_aug, (..., 15) -> (..., 15, 15)."""
        a = self._check_aug(q_aug)
        return self._dh(a)

    def _dh(self, a: np.ndarray) -> np.ndarray:
        return self._h_dh(a)[1]

    def _h_dh(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h(a) and dh(a) sharing their intermediate terms (the simulation hot path)."""
        eps = self.eps
        p = a[..., :3]
        th = np.tanh(p @ self.W.T)
        sp = 3.0 * (p @ _S.T)
        y = np.concatenate([p + 0.5 * eps * np.sin(sp), a[..., 3:] + self.coupling * th], axis=-1)
        jy = np.zeros(a.shape[:-1] + (self.n, self.n))
        jy[..., :3, :3] = np.eye(3) + (1.5 * eps * np.cos(sp))[..., :, None] * _S
        jy[..., 3:, :3] = self.coupling * (1.0 - th**2)[..., :, None] * self.W
        jy[..., 3:, 3:] = self._eye_mesh
        return y @ self.R.T, self.R @ jy

    def d2h(self, q_aug: np.ndarray, v: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """Second derivative d2h[v, w] (default w = v), (..., 15) -> (..., 15); symmetric bilinear."""
        a = self._check_aug(q_aug)
        v = as_state(v, self.n, "v")
        w = v if w is None else as_state(w, self.n, "w")
        return self._d2h(a, v, w)

    def _d2h(self, a: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        eps = self.eps
        p = a[..., :3]
        th = np.tanh(p @ self.W.T)
        d2ym = self.coupling * (-2.0 * th * (1.0 - th**2)) * (v[..., :3] @ self.W.T) * (w[..., :3] @ self.W.T)
        d2yp = -4.5 * eps * np.sin(3.0 * (p @ _S.T)) * (v[..., :3] @ _S.T) * (w[..., :3] @ _S.T)
        shape = np.broadcast_shapes(d2yp.shape[:-1], d2ym.shape[:-1])
        y2 = np.concatenate([np.broadcast_to(d2yp, shape + (3,)), np.broadcast_to(d2ym, shape + (12,))], axis=-1)
        return y2 @ self.R.T

    def dh_dot(self, q_aug: np.ndarray, qd_aug: np.ndarray) -> np.ndarray:
        """Time derivative of dh along qd_aug: dh_dot[:, j] = d2h[qd_aug, e_j], (..., 15, 15)."""
        a = self._check_aug(q_aug)
        ad = self._check_aug(qd_aug, "qd_aug")
        return transpose(self._d2h(a[..., None, :], ad[..., None, :], np.eye(self.n)))

    def to_aug(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) -> (q_aug, qd_aug) with qd_aug = dh^-1 qd."""
        a = self.h_inv(q)
        ad = np.linalg.solve(self._dh(a), as_state(qd, self.n, "qd")[..., None])[..., 0]
        return a, ad

    def from_aug(self, q_aug: np.ndarray, qd_aug: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q_aug, qd_aug) -> (q, qd) with qd = dh qd_aug."""
        a = self._check_aug(q_aug)
        ad = self._check_aug(qd_aug, "qd_aug")
        return self._h(a), mv(self._dh(a), ad)
