"""Checks of the learned latent *dynamics*, each against the true system pulled back through the model's own
embedding: the nominal latent terms Mc = dphi^T M(phi(z)) dphi, Cc, Dc, gc = dphi^T g(phi(z))
(:func:`rolnn.evaluation.checks.nominal_latent_terms`, eqs. pullback_dynamic_parameters, pullback_dissipation),
which a perfect latent model would equal. The loss and the residual angle watch the fibres; these watch the latent
Lagrangian that the controllers of Sec. method_part2 rely on.

Every check takes ``learned``: a function (z, zd) -> {"M", "Czd", "D", "g"} of (N, d, d) / (N, d) arrays, by default
the model's own LNN (:func:`learned_terms`), so that a check can be held against a known answer (the nominal terms
themselves give zero error).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import torch

from rolnn.core.model import ROLNN
from rolnn.evaluation.checks import nominal_latent_terms

if TYPE_CHECKING:
    from rolnn.systems.base import ExactModel

Terms = Callable[[np.ndarray, np.ndarray], dict[str, np.ndarray]]


def learned_terms(model: ROLNN) -> Terms:
    """The learned latent terms of ``model`` (float64) as a function (z, zd) (N, d) -> {M, Czd, D, g}."""

    def terms(z: np.ndarray, zd: np.ndarray) -> dict[str, np.ndarray]:
        dtype = next(model.parameters()).dtype
        with torch.no_grad():
            t = model.lnn.terms(torch.as_tensor(z, dtype=dtype), torch.as_tensor(zd, dtype=dtype))
        return {k: v.double().numpy() for k, v in t.items()}

    return terms


def _encode(model: ROLNN, q: np.ndarray, qd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    q = np.asarray(q, dtype=float).reshape(-1, model.n)
    qd = np.zeros_like(q) if qd is None else np.asarray(qd, dtype=float).reshape(-1, model.n)
    dtype = next(model.parameters()).dtype
    with torch.no_grad():
        z, zd = model.reduce(torch.as_tensor(q, dtype=dtype), torch.as_tensor(qd, dtype=dtype))
    return z.double().numpy(), zd.double().numpy()


def _summary(x: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(x)), "q25": float(np.percentile(x, 25)), "q75": float(np.percentile(x, 75))}


def gravity_check(model: ROLNN, system: ExactModel, q: np.ndarray, learned: Terms | None = None) -> dict:
    """(a) The latent gravity at z = rho(q) (q (N, n), at rest) against the nominal gc: per state the norm ratio
    |g| / |gc|, the cosine of the angle between them, and the relative error of the gravity acceleration
    |M^-1 g - Mc^-1 gc| / |Mc^-1 gc| (what a state at rest does first). Medians and quartiles over the states, and
    the per-state arrays."""
    z, zd = _encode(model, q)
    learned = learned or learned_terms(model)
    lt = learned(z, zd)
    nom = nominal_latent_terms(model, system, z, zd)
    g, gc = lt["g"], nom["g"]
    ng, ngc = np.linalg.norm(g, axis=-1), np.linalg.norm(gc, axis=-1)
    ratio = ng / np.maximum(ngc, 1e-300)
    cosine = np.sum(g * gc, axis=-1) / np.maximum(ng * ngc, 1e-300)
    acc = np.linalg.solve(lt["M"], g[..., None])[..., 0]
    acc_c = np.linalg.solve(nom["M"], gc[..., None])[..., 0]
    err = np.linalg.norm(acc - acc_c, axis=-1) / np.maximum(np.linalg.norm(acc_c, axis=-1), 1e-300)
    return {"norm_ratio": _summary(ratio), "cosine": _summary(cosine), "acceleration_error": _summary(err),
            "n_states": int(z.shape[0]), "per_state": {"norm_ratio": ratio, "cosine": cosine,
                                                        "acceleration_error": err}}


def acceleration_check(model: ROLNN, system: ExactModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray,
                       learned: Terms | None = None) -> dict:
    """(b) The latent acceleration under recorded forces: at (z, zd) = rho(q, qd), with the pulled-back force
    tau_c = dphi(z)^T tau (eq. pullback_dynamic_parameters), the learned M^-1 (tau_c - C zd - D zd - g) against
    the nominal Mc^-1 (tau_c - Cc zd - Dc zd - gc); q, qd, tau (N, n) (e.g. the samples of test windows).
    Median, quartiles and 90th percentile of the relative error, and the per-state array."""
    z, zd = _encode(model, q, qd)
    tau = np.asarray(tau, dtype=float).reshape(-1, model.n)
    if tau.shape[0] != z.shape[0]:
        raise ValueError(f"tau must have one force per state: {tau.shape[0]} forces for {z.shape[0]} states")
    dtype = next(model.parameters()).dtype
    with torch.no_grad():
        tau_c = model.latent_force(torch.as_tensor(z, dtype=dtype), torch.as_tensor(tau, dtype=dtype)).double().numpy()
    learned = learned or learned_terms(model)
    lt = learned(z, zd)
    nom = nominal_latent_terms(model, system, z, zd)
    rhs = tau_c - lt["Czd"] - (lt["D"] @ zd[..., None])[..., 0] - lt["g"]
    rhs_c = tau_c - (nom["C"] @ zd[..., None])[..., 0] - (nom["D"] @ zd[..., None])[..., 0] - nom["g"]
    acc = np.linalg.solve(lt["M"], rhs[..., None])[..., 0]
    acc_c = np.linalg.solve(nom["M"], rhs_c[..., None])[..., 0]
    err = np.linalg.norm(acc - acc_c, axis=-1) / np.maximum(np.linalg.norm(acc_c, axis=-1), 1e-300)
    return {"acceleration_error": {**_summary(err), "p90": float(np.percentile(err, 90))},
            "n_states": int(z.shape[0]), "per_state": err}


def dynamics_summary(model: ROLNN, system: ExactModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray
                     ) -> dict[str, float]:
    """The medians of :func:`gravity_check` at q and of :func:`acceleration_check` at (q, qd, tau) (N, n) as one
    flat record (norm ratio, cosine, gravity-acceleration error, acceleration error and its 90th percentile): the
    row of a snapshot in the learning chapter and in a sweep task's result."""
    g = gravity_check(model, system, q)
    a = acceleration_check(model, system, q, qd, tau)
    return {"gravity_norm_ratio": g["norm_ratio"]["median"], "gravity_cosine": g["cosine"]["median"],
            "gravity_acceleration_error": g["acceleration_error"]["median"],
            "acceleration_error": a["acceleration_error"]["median"],
            "acceleration_error_p90": a["acceleration_error"]["p90"]}


def nominal_terms(model: ROLNN, system: ExactModel) -> Terms:
    """The nominal latent terms of ``system`` through ``model``'s embedding as a ``learned`` function (the known
    answer: every check gives zero error with it)."""

    def terms(z: np.ndarray, zd: np.ndarray) -> dict[str, np.ndarray]:
        nom = nominal_latent_terms(model, system, z, zd)
        return {"M": nom["M"], "Czd": (nom["C"] @ zd[..., None])[..., 0], "D": nom["D"], "g": nom["g"]}

    return terms


def prediction_check(model: ROLNN, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float,
                     horizons: tuple[float, ...] = (0.1, 0.5, 1.0), n_starts: int = 20, seed: int = 0,
                     coordinates: Callable[[np.ndarray], np.ndarray] | None = None) -> dict:
    """(d) Open-loop prediction: the decoded latent RK4 rollout from rho(q, qd) at ``n_starts`` random samples of
    recorded runs q, qd, tau (N, K, n), driven by the recorded forces, against the recording, after each of
    ``horizons`` [s]. ``coordinates`` maps observed q (..., n) to the quantities compared (e.g. the pendulum's joint
    angles through the inverse observation map); default q itself. Per horizon the median over the starts of the
    error norm |coordinates(q_pred) - coordinates(q_true)|, and the median motion |coordinates(q_true(t)) -
    coordinates(q_true(0))| over the same time (what a prediction that the system stays put would err by).
    Rollouts that diverge count as infinite errors."""
    q, qd, tau = (np.asarray(x, dtype=float) for x in (q, qd, tau))
    n_traj, k_len, n = q.shape
    steps = [int(round(h / dt)) for h in horizons]
    if min(steps) < 1 or max(steps) >= k_len:
        raise ValueError(f"horizons {horizons} s need 1 to {k_len - 1} steps of {dt} s")
    horizon = max(steps)
    coordinates = coordinates or (lambda x: x)
    rng = np.random.default_rng(seed)
    tr = rng.integers(0, n_traj, n_starts)
    st = rng.integers(0, k_len - horizon, n_starts)
    idx = st[:, None] + np.arange(horizon + 1)
    q_true = q[tr[:, None], idx]
    dtype = next(model.parameters()).dtype
    with torch.no_grad():
        z0, zd0 = model.reduce(torch.as_tensor(q_true[:, 0], dtype=dtype),
                               torch.as_tensor(qd[tr, st], dtype=dtype))
        zs, zds = model.rollout(z0, zd0, torch.as_tensor(tau[tr[:, None], idx[:, :horizon]], dtype=dtype), dt)
        q_pred = model.decode(zs[:, steps].reshape(-1, model.d)).double().numpy().reshape(n_starts, len(steps), n)
    finite = np.isfinite(q_pred).all(axis=-1)  # (starts, horizons): a diverged rollout is not mapped (it may not be)
    c_true = coordinates(q_true[:, steps])
    c_pred = coordinates(np.where(finite[..., None], q_pred, q_true[:, steps]))
    err = np.linalg.norm(c_pred - c_true, axis=-1)
    err = np.where(finite & np.isfinite(err), err, np.inf)
    motion = np.linalg.norm(c_true - coordinates(q_true[:, :1]), axis=-1)
    return {f"{h:g}": {"error": float(np.median(err[:, i])), "motion": float(np.median(motion[:, i]))}
            for i, h in enumerate(horizons)}
