"""Analyses that need the augmented pendulum's exact model: the floor of a 3-D reduction of its data and the residual
angle of the exact Euclidean-orthogonal projection (DESIGN section 9).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rolnn.core.geometry import riemannian_angle

if TYPE_CHECKING:
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum


def mesh_floor_rmse(system: AugmentedPendulum, q_aug: np.ndarray) -> float:
    """RMSE of reconstructing q = h(q_aug) from the pendulum DoFs alone, h(q_pend, 0): the error of
    the ideal 3-D nonlinear reduction, set by the mesh motion (the 'noise' of the paper)."""
    a = np.asarray(q_aug, dtype=float).reshape(-1, 15)
    a0 = a.copy()
    a0[:, 3:] = 0.0
    return float(np.sqrt(np.mean((system.h(a) - system.h(a0)) ** 2)))


def ideal_projection_residual_angles(system: AugmentedPendulum, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """DESIGN section 9: how far apart the Euclidean-orthogonal and the M-orthogonal fibres of the ideal 3-D
    submanifold {h(q_pend, 0)} are, with no training. At the foot point a0 = (q_pend, 0) of each state q (N, n)
    (q_pend from h^-1(q)), with T = dh(a0)[:, :3] its tangent, the Euclidean-orthogonal projection
    P_E = T (T^T T)^-1 T^T and the true M(h(a0)): 90 deg - alpha (eq. riemannian_angle_between_image_and_nullspace)
    of P_E for the velocities qd (N, n), in rad, (N,). 0 where the two kinds of fibre coincide (coupling 0)."""
    a = system.h_inv(np.asarray(q, dtype=float).reshape(-1, system.n))
    a0 = a.copy()
    a0[:, 3:] = 0.0
    t = system.dh(a0)[..., :3]
    tt = np.swapaxes(t, -1, -2)
    p = t @ np.linalg.solve(tt @ t, tt)
    mass = system.mass_matrix(system.h(a0))
    return np.pi / 2 - riemannian_angle(p, np.asarray(qd, dtype=float).reshape(-1, system.n), mass)
