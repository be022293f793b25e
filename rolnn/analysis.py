"""Analysis of runs, data and learned models: energy balance, reducibility, Riemannian angles, rollouts."""

from __future__ import annotations

import numpy as np
import torch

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


# ----------------------------------------------------------------------------- learned models
def _t(x: np.ndarray) -> torch.Tensor:
    return torch.tensor(np.asarray(x, dtype=np.float64))


def projection_matrices(model: object, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """d rho(q) (N, d, n), d phi(rho(q)) (N, n, d) and P = d phi d rho (N, n, n) of a float64 RO-LNN."""
    with torch.no_grad():
        qt = _t(q).reshape(-1, model.n)
        z, drho, _, _ = model.ae.encode_jet(qt)
        dphi = model.decoder_jacobian(z)
    drho, dphi = drho.numpy(), dphi.numpy()
    return drho, dphi, dphi @ drho


def riemannian_angles(model: object, system: object, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Eq. riemannian_angle_between_image_and_nullspace with the system's true M(q): alpha (N,) in [0, pi/2]."""
    from rolnn.geometry import riemannian_angle

    q = np.asarray(q, dtype=float).reshape(-1, model.n)
    qd = np.asarray(qd, dtype=float).reshape(-1, model.n)
    _, _, p = projection_matrices(model, q)
    return riemannian_angle(p, qd, system.mass_matrix(q))


def reconstruction_rmse(model: object, q: np.ndarray, qd: np.ndarray) -> tuple[float, float]:
    """RMSE per coordinate of the lifted AE projection Pi_AE(q, qd) against (q, qd)."""
    with torch.no_grad():
        qt, qdt = _t(q).reshape(-1, model.n), _t(qd).reshape(-1, model.n)
        qr, qdr = model.project(qt, qdt)
    return float(torch.sqrt(((qr - qt) ** 2).mean())), float(torch.sqrt(((qdr - qdt) ** 2).mean()))


def rollout_errors(model: object, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float, horizon: int,
                   n_starts: int = 20, seed: int = 0) -> dict[str, np.ndarray | float]:
    """Decoded latent RK4 rollouts over ``horizon`` steps from ``n_starts`` random states of runs
    q, qd, tau (N, K, n), driven by the recorded forces. Returns the per-step RMSE of q and qd (H + 1,),
    the values at the horizon, and one example (true and predicted q of the first start)."""
    rng = np.random.default_rng(seed)
    n_traj, k_len, n = q.shape
    tr = rng.integers(0, n_traj, n_starts)
    st = rng.integers(0, k_len - horizon, n_starts)
    idx = st[:, None] + np.arange(horizon + 1)
    q_true, qd_true = q[tr[:, None], idx], qd[tr[:, None], idx]
    taus = _t(tau[tr[:, None], idx[:, :horizon]])
    with torch.no_grad():
        z0, zd0 = model.reduce(_t(q_true[:, 0]), _t(qd_true[:, 0]))
        zs, zds = model.rollout(z0, zd0, taus, dt)
        qp, qdp = model.lift(zs.reshape(-1, model.d), zds.reshape(-1, model.d))
    qp = qp.numpy().reshape(n_starts, horizon + 1, n)
    qdp = qdp.numpy().reshape(n_starts, horizon + 1, n)
    rmse_q = np.sqrt(np.mean((qp - q_true) ** 2, axis=(0, 2)))
    rmse_qd = np.sqrt(np.mean((qdp - qd_true) ** 2, axis=(0, 2)))
    return {"rmse_q": rmse_q, "rmse_qd": rmse_qd, "final_rmse_q": float(rmse_q[-1]),
            "final_rmse_qd": float(rmse_qd[-1]), "example_true": q_true[0], "example_pred": qp[0],
            "t": np.arange(horizon + 1) * dt}


def pullback_gain_eigenvalues(model: object, q: np.ndarray, k_full: np.ndarray) -> np.ndarray:
    """App. gains: eigenvalues (N, d) of the pullback d phi^T K d phi of a full-order gain K (n, n) at the
    latent points rho(q) of the samples q (N, n)."""
    with torch.no_grad():
        z = model.encode(_t(q).reshape(-1, model.n))
        dphi = model.decoder_jacobian(z).numpy()
    return np.linalg.eigvalsh(np.swapaxes(dphi, -1, -2) @ np.asarray(k_full) @ dphi)


def design_latent_gains(model: object, q: np.ndarray, kd_full: np.ndarray, kp_over_kd: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """App. gains: a constant diagonal latent Kd from the median eigenvalues (ascending) of the pullback of a
    constant full-order Kd over the data, and Kp = kp_over_kd * Kd. Returns the two diagonals (d,)."""
    kd = np.median(pullback_gain_eigenvalues(model, q, kd_full), axis=0)
    return kp_over_kd * kd, kd
