"""Analysis of runs and data: energy balance, amplitudes, linear reducibility."""

from __future__ import annotations

import numpy as np

from rolnn.systems.base import Trajectory


def energy_balance(system: object, traj: Trajectory) -> dict[str, np.ndarray | float]:
    """Energy bookkeeping of a simulated run of the augmented pendulum, all (T,) arrays.

    ``energy`` E(t); ``work`` the cumulative work of the applied force (MuJoCo holds the augmented
    force dh(q_aug,k)^T tau_k over each step, so its work is exact); ``dissipated`` the cumulative
    integral of qd^T D qd (trapezoid rule); ``defect`` = max |E - E0 - work + dissipated| relative
    to the energy range of the run (0 for an exact simulator).
    """
    if traj.q_aug is None:
        raise ValueError("energy_balance needs the augmented coordinates of the run (traj.q_aug)")
    dt = traj.dt
    energy = system.energy(traj.q, traj.qd)
    power_d = np.einsum("ti,tij,tj->t", traj.qd, system.damping(traj.q), traj.qd)
    dissipated = np.concatenate([[0.0], np.cumsum(0.5 * (power_d[1:] + power_d[:-1]) * dt)])
    force_aug = np.einsum("tij,ti->tj", system.dh(traj.q_aug), traj.tau)
    work = np.concatenate([[0.0], np.cumsum(np.einsum("ti,ti->t", force_aug[:-1], np.diff(traj.q_aug, axis=0)))])
    scale = max(float(np.ptp(energy)), float(np.abs(work).max()), 1e-12)
    defect = float(np.abs(energy - energy[0] - work + dissipated).max() / scale)
    return {"t": traj.t, "energy": energy, "work": work, "dissipated": dissipated, "defect": defect}


def pca_reconstruction_rmse(x: np.ndarray, k: int) -> float:
    """RMSE (per coordinate) of the best rank-k affine (PCA) reconstruction of samples x (N, n)."""
    x = np.asarray(x, dtype=float).reshape(-1, np.shape(x)[-1])
    xc = x - x.mean(axis=0)
    _, s, _ = np.linalg.svd(xc, full_matrices=False)
    return float(np.sqrt(np.sum(s[k:] ** 2) / xc.size))


def mesh_floor_rmse(system: object, q_aug: np.ndarray) -> float:
    """RMSE of reconstructing q = h(q_aug) from the pendulum DoFs alone, h(q_pend, 0): the error of
    the ideal 3-D nonlinear reduction, set by the mesh motion (the 'noise' of the paper)."""
    a = np.asarray(q_aug, dtype=float).reshape(-1, 15)
    a0 = a.copy()
    a0[:, 3:] = 0.0
    return float(np.sqrt(np.mean((system.h(a) - system.h(a0)) ** 2)))
