"""App. gains: latent gains from a full-order gain, by the pullback d phi^T K d phi over the training data."""

from __future__ import annotations

import numpy as np
import torch

from rolnn.control.base import LatentModel


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.tensor(np.asarray(x, dtype=np.float64))


def pullback_gains(model: LatentModel, q: np.ndarray, k_full: np.ndarray) -> np.ndarray:
    """App. gains: the pullbacks d phi^T K d phi (N, d, d) of a full-order gain K (n, n) at the latent points
    rho(q) of the samples q (N, n)."""
    with torch.no_grad():
        z = model.encode(_t(q).reshape(-1, model.n))
        dphi = model.decoder_jacobian(z).numpy()
    return np.swapaxes(dphi, -1, -2) @ np.asarray(k_full) @ dphi


def design_latent_gains(model: LatentModel, q: np.ndarray, kd_full: np.ndarray, kp_over_kd: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """App. gains: a constant diagonal latent Kd, the diagonal of the entry-wise median over the data of the
    pullback d phi^T Kd d phi of a constant full-order Kd, and Kp = kp_over_kd * Kd. Returns the two diagonals (d,).

    Each latent axis gets the gain that the full-order gain has along it. (Until December 2026 this took the
    sorted median eigenvalues, which are not attached to axes: on the coupled model the median pullback's
    diagonal was (7.5, 4.8, 9.6) and z1 got about 4x too little.)"""
    kd = np.diagonal(np.median(pullback_gains(model, q, kd_full), axis=0)).copy()
    if not np.all(np.isfinite(kd)) or np.any(kd <= 0):
        raise ValueError(f"the median pullback gain has a non-positive diagonal {kd}; check the model and kd_full")
    return kp_over_kd * kd, kd
