"""Analysis of runs, data and learned models: energy balance, reducibility, Riemannian angles, rollouts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from rolnn.control import make_controller
from rolnn.core.geometry import m_orthogonal_inverse, riemannian_angle
from rolnn.core.model import ROLNN
from rolnn.systems.base import Trajectory

if TYPE_CHECKING:
    from rolnn.systems.base import EnergySystem, ExactModel


def energy_balance(system: EnergySystem, traj: Trajectory) -> dict[str, np.ndarray | float]:
    """Energy bookkeeping of a simulated run of any system with ``energy(q, qd)`` (the augmented pendulum, the toy
    system of the tests), all (T,) arrays.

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


# ----------------------------------------------------------------------------- learned models
def _t(x: np.ndarray) -> torch.Tensor:
    return torch.tensor(np.asarray(x, dtype=np.float64))


def projection_matrices(model: ROLNN, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """d rho(q) (N, d, n), d phi(rho(q)) (N, n, d) and P = d phi d rho (N, n, n) of a float64 RO-LNN."""
    with torch.no_grad():
        qt = _t(q).reshape(-1, model.n)
        z, drho, _, _ = model.ae.encode_jet(qt)
        dphi = model.decoder_jacobian(z)
    drho, dphi = drho.numpy(), dphi.numpy()
    return drho, dphi, dphi @ drho


def riemannian_angles(model: ROLNN, system: ExactModel, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Eq. riemannian_angle_between_image_and_nullspace with the system's true M(q): alpha (N,) in [0, pi/2]."""

    q = np.asarray(q, dtype=float).reshape(-1, model.n)
    qd = np.asarray(qd, dtype=float).reshape(-1, model.n)
    _, _, p = projection_matrices(model, q)
    return riemannian_angle(p, qd, system.mass_matrix(q))


def reconstruction_rmse(model: ROLNN, q: np.ndarray, qd: np.ndarray) -> tuple[float, float]:
    """RMSE per coordinate of the lifted AE projection Pi_AE(q, qd) against (q, qd)."""
    with torch.no_grad():
        qt, qdt = _t(q).reshape(-1, model.n), _t(qd).reshape(-1, model.n)
        qr, qdr = model.project(qt, qdt)
    return float(torch.sqrt(((qr - qt) ** 2).mean())), float(torch.sqrt(((qdr - qdt) ** 2).mean()))


def rollout_errors(model: ROLNN, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float, horizon: int,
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


# ------------------------------------------------------------ identities (App. latent_convergence_bounds)
def _sym_sqrt(m: np.ndarray) -> np.ndarray:
    lam, u = np.linalg.eigh(m)
    return (u * np.sqrt(lam)[..., None, :]) @ np.swapaxes(u, -1, -2)


def min_m_angle(dphi: np.ndarray, drho: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Smallest M-principal angle between im(P) = im(d phi) and ker(P) = ker(d rho), (N,) in [0, pi/2]."""
    out = np.empty(dphi.shape[0])
    for i in range(dphi.shape[0]):
        s = _sym_sqrt(mass[i])
        a = np.linalg.qr(s @ dphi[i])[0]
        ker = np.linalg.svd(drho[i])[2][drho.shape[1]:].T  # (n, n - d) basis of ker(d rho)
        b = np.linalg.qr(s @ ker)[0]
        cos = np.linalg.svd(a.T @ b, compute_uv=False)
        out[i] = np.arccos(np.clip(cos.max(), 0.0, 1.0))
    return out


def projection_identities(model: ROLNN, system: ExactModel, z: np.ndarray, zd: np.ndarray) -> dict[str, np.ndarray]:
    """Numerical checks (float64) of the geometry of App. latent_convergence_bounds at the embedded states
    q = phi(z), qd = d phi zd of a learned RO-LNN, with the system's true M, C, D, g. Returns per-sample arrays:
    residuals that must vanish, the three terms of Delta_perp with their bounds, and the angles."""
    with torch.no_grad():
        zt, zdt = _t(z), _t(zd)
        q, dphi, qd, d2phi = model.ae.decode_jet(zt, zdt)
        z_back, drho, _, d2rho = model.ae.encode_jet(q, qd)
        lnn = model.lnn
        terms = lnn.terms(zt, zdt)
        tau_c = (terms["Czd"] + (terms["D"] @ zdt[..., None])[..., 0] + terms["g"]).numpy()  # learned feedforward
    q, dphi, qd, d2phi = q.numpy(), dphi.numpy(), qd.numpy(), d2phi.numpy()
    drho, d2rho, z_back = drho.numpy(), d2rho.numpy(), z_back.numpy()
    n, d = dphi.shape[1], dphi.shape[2]
    mass, cor, grav, damp = system.dynamics_terms(q, qd)
    dphit = np.swapaxes(dphi, -1, -2)
    m_c = dphit @ mass @ dphi
    mv = lambda a, b: (a @ b[..., None])[..., 0]  # noqa: E731
    c_zd = mv(dphit @ cor @ dphi, zd) + mv(dphit @ mass, d2phi)  # eq. pullback_coriolis
    d_c, g_c = dphit @ damp @ dphi, mv(dphit, grav)
    m_inv = np.linalg.inv(mass)
    pinv = m_orthogonal_inverse(dphi, mass)
    p, p_perp = dphi @ drho, dphi @ pinv
    e_perp = drho - pinv
    bias = mv(cor + damp, qd)

    def delta_perp(dr: np.ndarray, d2r_qd: np.ndarray) -> np.ndarray:
        proj = m_c @ dr @ m_inv
        return (mv(proj @ np.swapaxes(dr, -1, -2), tau_c) - tau_c + mv(m_c, d2r_qd) + c_zd + mv(d_c, zd)
                - mv(proj, bias) - mv(proj, grav) + g_c)

    dp = delta_perp(drho, d2rho)
    dp_orth = delta_perp(pinv, -mv(pinv, d2phi))
    t1 = mv(m_c @ drho @ m_inv @ np.swapaxes(drho, -1, -2) - np.eye(d), tau_c)
    t2 = mv(dphit @ mass @ (np.eye(n) - dphi @ drho), d2phi)
    t3 = mv(dphit - m_c @ drho @ m_inv, bias + grav)

    lam = np.linalg.eigvalsh(mass)
    kappa = lam[:, -1] / lam[:, 0]
    alpha = min_m_angle(dphi, drho, mass)
    cot = 1.0 / np.tan(np.maximum(alpha, 1e-12))
    nrm = lambda a: np.linalg.norm(a, axis=-1)  # noqa: E731
    spec = lambda a: np.linalg.norm(a, ord=2, axis=(-2, -1))  # noqa: E731
    b1 = cot**2 * kappa * spec(dphi) * spec(pinv) * nrm(tau_c)
    b2 = cot * lam[:, -1] * spec(dphi) * nrm(d2phi)
    b3 = cot * np.sqrt(kappa) * spec(dphi) * (nrm(grav) + spec(cor) * nrm(qd) + spec(damp) * nrm(qd))
    scale = np.maximum(nrm(t1) + nrm(t2) + nrm(t3), 1e-300)
    return {
        "rho_phi_minus_z": np.abs(z_back - z).max(axis=-1),
        "drho_dphi_minus_I": np.abs(drho @ dphi - np.eye(d)).max(axis=(-2, -1)),
        "d2rho_identity": np.abs(d2rho + mv(drho, d2phi)).max(axis=-1),
        "E_perp_dphi": np.abs(e_perp @ dphi).max(axis=(-2, -1)),
        "dphi_E_perp_minus_P_diff": np.abs(dphi @ e_perp - (p - p_perp)).max(axis=(-2, -1)),
        "delta_perp_orthogonal_rel": nrm(dp_orth) / scale,
        "three_terms_minus_definition_rel": nrm(dp - (t1 + t2 + t3)) / scale,
        "delta_perp_norm": nrm(dp),
        "terms": np.stack([nrm(t1), nrm(t2), nrm(t3)], axis=-1),
        "bounds": np.stack([b1, b2, b3], axis=-1),
        "alpha_min": alpha,
    }


def latent_structure_residuals(model: ROLNN, z: np.ndarray, zd: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """The learned LNN's Lagrangian structure at (z, zd): |Mdot - 2C + (Mdot - 2C)^T| (skew-symmetry) relative to
    |Mdot|, and the Lyapunov identity of Cor. latent_system_converges, Vdot + ed^T (D + Kd) ed = 0 for the nominal
    closed loop with unit gains and random errors (relative)."""
    rng = np.random.default_rng(seed)
    with torch.no_grad():
        zt, zdt = _t(z), _t(zd)
        m, dm = model.lnn.mass_derivatives(zt)
        c = model.lnn.coriolis(zt, zdt)
        dmat = model.lnn.damping(zt)
    m, dm, c, dmat = m.numpy(), dm.numpy(), c.numpy(), dmat.numpy()
    mdot = np.einsum("bijk,bk->bij", dm, np.asarray(zd))
    skew = mdot - 2 * c
    skew_res = np.abs(skew + np.swapaxes(skew, -1, -2)).max(axis=(-2, -1)) / np.abs(mdot).max(axis=(-2, -1))
    d = m.shape[-1]
    e, ed = rng.standard_normal((m.shape[0], d)), rng.standard_normal((m.shape[0], d))
    kp, kd = np.eye(d), np.eye(d)
    edd = np.linalg.solve(m, -(c + dmat + kd) @ ed[..., None] - (kp @ e[..., None]))[..., 0]
    vdot = (np.einsum("bi,bij,bj->b", ed, m, edd) + 0.5 * np.einsum("bi,bij,bj->b", ed, mdot, ed)
            + np.einsum("bi,ij,bj->b", ed, kp, e))
    claim = -np.einsum("bi,bij,bj->b", ed, dmat + kd, ed)
    return {"skew_rel": skew_res, "lyapunov_rel": np.abs(vdot - claim) / np.abs(claim)}


# ------------------------------------------------------------ ISS measured (Thm. latentISS)
def nominal_latent_terms(model: ROLNN, system: ExactModel, z: np.ndarray, zd: np.ndarray, h: float = 1e-6
                         ) -> dict[str, np.ndarray]:
    """Nominal (pullback) latent parameters through the learned embedding and the true system
    (eqs. pullback_dynamic_parameters, pullback_dissipation): Mc(z) = dphi^T M(phi(z)) dphi, Dc, gc, and the
    Christoffel matrix Cc(z, zd) of Mc, whose derivatives are taken by central differences (step h). (N, d, d)."""
    z = np.asarray(z, dtype=float)
    zd = np.asarray(zd, dtype=float)

    def pulled(zz: np.ndarray):
        with torch.no_grad():
            q, dphi, _, _ = model.ae.decode_jet(_t(zz))
        q, dphi = q.numpy(), dphi.numpy()
        zero = np.zeros_like(q)
        mass, _, grav, damp = system.dynamics_terms(q, zero)
        dphit = np.swapaxes(dphi, -1, -2)
        return dphit @ mass @ dphi, dphit @ damp @ dphi, (dphit @ grav[..., None])[..., 0]

    m_c, d_c, g_c = pulled(z)
    d = z.shape[-1]
    dm = np.stack([(pulled(z + h * e)[0] - pulled(z - h * e)[0]) / (2 * h) for e in np.eye(d)], axis=1)  # (N, k, i, j)
    c_c = 0.5 * (np.einsum("nkij,nk->nij", dm, zd) + np.einsum("njik,nk->nij", dm, zd)
                 - np.einsum("nijk,nk->nij", dm, zd))
    return {"M": m_c, "C": c_c, "D": d_c, "g": g_c}


def latent_coverage(model: ROLNN, q_train: np.ndarray, qd_train: np.ndarray, q: np.ndarray, qd: np.ndarray,
                    lo: float = 0.5, hi: float = 99.5) -> dict[str, float]:
    """Where a trajectory (q, qd (T, n)) lies relative to the training data, in the latent space: the fraction
    of its samples whose z = rho(q) leaves the per-axis [lo, hi] percentile box of the training latents, and its
    largest |zd| = |d rho qd| over the training data's ``hi`` percentile of |zd|. A learned model is only
    trained inside that box; outside it M(z) and the other learned terms are extrapolations."""
    with torch.no_grad():
        z_tr, zd_tr = model.reduce(_t(q_train).reshape(-1, model.n), _t(qd_train).reshape(-1, model.n))
        z, zd = model.reduce(_t(q).reshape(-1, model.n), _t(qd).reshape(-1, model.n))
    z_tr, zd_tr, z, zd = (x.numpy() for x in (z_tr, zd_tr, z, zd))
    box_lo, box_hi = np.percentile(z_tr, lo, axis=0), np.percentile(z_tr, hi, axis=0)
    outside = np.any((z < box_lo) | (z > box_hi), axis=1)
    speed_ref = float(np.percentile(np.linalg.norm(zd_tr, axis=1), hi))
    return {"fraction_outside": float(outside.mean()),
            "max_speed_over_train": float(np.linalg.norm(zd, axis=1).max() / speed_ref)}


def lift_floor(drho: np.ndarray, force: np.ndarray) -> float:
    """min over tau of |drho^T tau - f| / |f| for a chart Jacobian drho (d, n) and a force f (n,): the part of f
    that no lifted latent force can produce (least squares)."""
    best = np.linalg.lstsq(drho.T, force, rcond=None)[0]
    return float(np.linalg.norm(drho.T @ best - force) / max(np.linalg.norm(force), 1e-12))


def feedforward_error(model: ROLNN, system: ExactModel, reference: object, times: np.ndarray) -> dict[str, float]:
    """How well the learned model knows the force a reference needs: at the reference states (q_d, qd_d, qdd_d)
    at ``times``, the RO-LNN feedforward lifted by the encoder pullback, d rho^T [M zdd_d + (C + D) zd_d + g]
    (eqs. reduced_pd_ff_controllaw and torque_reconstruction without feedback), against the exact full-order
    feedforward M qdd_d + (C + D) qd_d + g of ``system``; and the same with the *nominal* latent terms (the true
    system pulled back through the learned embedding, :func:`nominal_latent_terms`) in place of the learned LNN,
    which separates the error of the latent model from the error of the embedding and its lift.

    Any lift d rho^T tau_c spans only d directions of the n-dimensional force space, so no latent model can do
    better than the least-squares floor min_tau |d rho^T tau - exact| / |exact|, also returned.

    Returns the median and 90th percentile of the relative error |learned - exact| / |exact|, the medians of
    |nominal - exact| / |exact| and of the floor, and the median |exact| (generalized force in q-coordinates)."""
    ctrl = make_controller("rolnn", reference, np.eye(model.d), np.eye(model.d), model=model)
    rows = []
    for t in np.asarray(times, dtype=float):
        q_d, qd_d, qdd_d = reference(float(t))
        tau, lt = ctrl.latent_torque(float(t), q_d, qd_d, feedback=False)
        rows.append((q_d, qd_d, qdd_d, tau, lt, ctrl.latent_reference(float(t))))
    if not rows:
        raise ValueError("feedforward_error needs at least one time")
    # the nominal terms of all reference states in one batch (their finite differences are per state)
    nom = nominal_latent_terms(model, system, np.stack([r[4].z for r in rows]), np.stack([r[4].zd for r in rows]))
    rel, rel_nom, floor, mag = [], [], [], []
    for i, (q_d, qd_d, qdd_d, tau, lt, (_, zd_d, zdd_d)) in enumerate(rows):
        tau_nom = nom["M"][i] @ zdd_d + (nom["C"][i] + nom["D"][i]) @ zd_d + nom["g"][i]
        exact = system.feedforward(q_d, qd_d, qd_d, qdd_d)
        scale = max(np.linalg.norm(exact), 1e-12)
        rel.append(np.linalg.norm(lt.drho.T @ tau - exact) / scale)
        rel_nom.append(np.linalg.norm(lt.drho.T @ tau_nom - exact) / scale)
        floor.append(lift_floor(lt.drho, exact))
        mag.append(np.linalg.norm(exact))
    rel = np.asarray(rel)
    return {"median_relative": float(np.median(rel)), "p90_relative": float(np.percentile(rel, 90)),
            "nominal_median_relative": float(np.median(rel_nom)), "floor_median_relative": float(np.median(floor)),
            "median_exact_norm": float(np.median(mag))}


def _rollout_until_divergence(model: ROLNN, z0: torch.Tensor, zd0: torch.Tensor, u: torch.Tensor, dt: float,
                              hold: str, chunk: int = 100) -> tuple[torch.Tensor, torch.Tensor]:
    """One run's latent rollout (z0, zd0 (1, d), u (1, H, w)) up to the step where it stops being finite or the
    dynamics raise; from that step on z, zd are inf. Chunks of ``chunk`` steps, the failing chunk step by step.
    Returns z, zd (1, H + 1, d)."""
    steps = u.shape[1]
    zs, zds = [z0[:, None]], [zd0[:, None]]
    z, zd, k = z0, zd0, 0

    def ok(a: torch.Tensor, b: torch.Tensor) -> bool:
        return bool(torch.isfinite(a).all() and torch.isfinite(b).all())

    while k < steps:
        c = min(chunk, steps - k)
        try:
            a, b = model.rollout(z, zd, u[:, k: k + c], dt, hold=hold)
            good = ok(a, b)
        except FloatingPointError:
            good = False
        if not good and c > 1:
            chunk = 1  # find the step: one at a time from here
            continue
        if not good:
            break
        zs.append(a[:, 1:])
        zds.append(b[:, 1:])
        z, zd, k = a[:, -1], b[:, -1], k + c
    z_out, zd_out = torch.cat(zs, dim=1), torch.cat(zds, dim=1)
    if k < steps:  # diverged at step k + 1
        pad = z0.new_full((1, steps - k, z0.shape[-1]), float("inf"))
        z_out, zd_out = torch.cat([z_out, pad], dim=1), torch.cat([zd_out, pad], dim=1)
    return z_out, zd_out


def open_loop_prediction(model: ROLNN, q: np.ndarray, qd: np.ndarray, u: np.ndarray, dt: float,
                         hold: str = "latent", diverged: str = "raise") -> dict[str, np.ndarray]:
    """Open-loop prediction of recorded runs by an RO-LNN: the latent RK4 rollout from the encoded first state
    rho(q[:, 0], qd[:, 0]) under the recorded inputs (u[:, k] acts on [t_k, t_k + dt)), decoded by phi.

    q, qd (R, K, n); u (R, K, w) or (R, K - 1, w), w = m for a model with learned actuation, else n (forces).
    Returns z_pred, zd_pred (R, K, d), q_pred (R, K, n), the encoded truth z_true (R, K, d) and ``diverged_step``
    (R,): the first sample of each run whose prediction is not finite (-1: none).

    A rollout that diverges (non-finite, or the dynamics raise FloatingPointError): ``diverged="raise"``
    (default) raises FloatingPointError with the step; ``diverged="record"`` keeps it as diverged, the rule for
    diverged runs everywhere in the book (they count as infinitely bad): that run is rolled out alone up to the
    step where it diverges, and its z_pred, zd_pred, q_pred are inf from there on, so any error against the truth
    is inf; the other runs are unaffected."""
    q, qd, u = (np.asarray(x, dtype=float) for x in (q, qd, u))
    if diverged not in ("raise", "record"):
        raise ValueError(f"diverged must be 'raise' or 'record', got {diverged!r}")
    if q.ndim != 3 or q.shape[-1] != model.n or qd.shape != q.shape:
        raise ValueError(f"q, qd must have shape (runs, samples, {model.n}); got {q.shape}, {qd.shape}")
    r, k, n = q.shape
    if k < 2:
        raise ValueError("need at least 2 samples per run")
    width = model.m if getattr(model, "actuation", None) is not None else n
    if u.ndim != 3 or u.shape[0] != r or u.shape[1] not in (k, k - 1) or u.shape[2] != width:
        raise ValueError(f"u must have shape ({r}, {k} or {k - 1}, {width}); got {u.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(u))):
        raise ValueError("q, qd and u must be finite")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0, got {dt}")
    with torch.no_grad():
        z0, zd0 = model.reduce(_t(q[:, 0]), _t(qd[:, 0]))
        uu = _t(u[:, : k - 1])
        try:
            zs, zds = model.rollout(z0, zd0, uu, dt, hold=hold)
            redo = (~(torch.isfinite(zs).all(dim=-1) & torch.isfinite(zds).all(dim=-1)).all(dim=1)).nonzero()
        except FloatingPointError as exc:
            if diverged == "raise":
                raise FloatingPointError(f"the latent rollout diverged ({exc})") from exc
            zs, zds = z0.new_empty((r, k, model.d)), z0.new_empty((r, k, model.d))
            redo = torch.arange(r)[:, None]
        if diverged == "raise" and redo.numel():
            bad = ~torch.isfinite(zs).all(dim=-1).all(dim=0) | ~torch.isfinite(zds).all(dim=-1).all(dim=0)
            raise FloatingPointError(f"the latent rollout diverged at step {int(bad.nonzero()[0])} of {k - 1}")
        for i in redo[:, 0].tolist():  # alone, so that a diverging run cannot touch the others
            zs[i: i + 1], zds[i: i + 1] = _rollout_until_divergence(model, z0[i: i + 1], zd0[i: i + 1],
                                                                    uu[i: i + 1], dt, hold)
        finite = torch.isfinite(zs).all(dim=-1) & torch.isfinite(zds).all(dim=-1)  # (R, K)
        zs, zds = torch.where(finite[..., None], zs, float("inf")), torch.where(finite[..., None], zds, float("inf"))
        qp = zs.new_full((r, k, n), float("inf"))
        if finite.any():
            qp[finite], _ = model.lift(zs[finite], zds[finite])
        zt, _ = model.reduce(_t(q).reshape(-1, n), _t(qd).reshape(-1, n))
    first = torch.where(finite.all(dim=1), -1, (~finite).int().argmax(dim=1))
    return {"z_pred": zs.numpy(), "zd_pred": zds.numpy(), "q_pred": qp.numpy(),
            "z_true": zt.numpy().reshape(r, k, model.d), "diverged_step": first.numpy()}


def displacement_agreement(d_true: np.ndarray, d_pred: np.ndarray) -> dict[str, np.ndarray]:
    """How well predicted displacements d_pred reproduce true ones d_true (R, k): the cosine of the angle
    between them (1: the right direction, 0: unrelated, -1: opposite) and the length ratio
    |d_pred| / |d_true|, (R,) each; NaN where a displacement is zero (no direction to compare)."""
    d_true, d_pred = np.asarray(d_true, dtype=float), np.asarray(d_pred, dtype=float)
    if d_true.ndim != 2 or d_pred.shape != d_true.shape:
        raise ValueError(f"d_true and d_pred must have the same shape (runs, k); got {d_true.shape}, {d_pred.shape}")
    nt, npred = np.linalg.norm(d_true, axis=-1), np.linalg.norm(d_pred, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = np.where((nt > 0) & (npred > 0), np.sum(d_true * d_pred, axis=-1) / (nt * npred), np.nan)
        ratio = np.where(nt > 0, npred / nt, np.nan)
    return {"cos": np.clip(cos, -1.0, 1.0), "ratio": ratio}


def latent_term_scales(model: ROLNN, q: np.ndarray, qd: np.ndarray) -> dict[str, float]:
    """Median sizes of the learned latent forces over states q, qd (N, n) (eq. reducedequationsofmotion): the
    potential force |g(z)|, the damping force |D(z) zd|, the Coriolis force |C(z, zd) zd| and, for a model with
    learned actuation, the input force per unit input: the largest singular value of the latent actuation
    d phi^T B_theta(phi(z)) (d, m) (per rad/s for the puppet). A term whose median is orders of magnitude below
    the others plays no part in the model (e.g. a collapsed potential network)."""
    q, qd = np.asarray(q, dtype=float).reshape(-1, model.n), np.asarray(qd, dtype=float).reshape(-1, model.n)
    if qd.shape != q.shape:
        raise ValueError(f"q and qd must have the same shape, got {q.shape}, {qd.shape}")
    with torch.no_grad():
        z, zd = model.reduce(_t(q), _t(qd))
        terms = model.lnn.terms(z, zd)
        out = {k: torch.linalg.norm(v, dim=-1) for k, v in (
            ("potential", terms["g"]), ("damping", (terms["D"] @ zd[..., None])[..., 0]), ("coriolis", terms["Czd"]))}
        if getattr(model, "actuation", None) is not None:
            out["input_per_unit"] = torch.linalg.matrix_norm(model.latent_actuation(z), ord=2)
    return {k: float(v.median()) for k, v in out.items()}
