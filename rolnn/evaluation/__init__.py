"""Evaluation of a learned model and its closed loops: model checks (angles, projections, rollouts, coverage),
the ISS measurement of Sec. stability, error statistics, and :class:`Claim` records (the thresholds of every claim
of the paper live in :mod:`rolnn.evaluation.claims`)."""

from __future__ import annotations

from rolnn.evaluation.checks import (
    displacement_agreement,
    energy_balance,
    feedforward_error,
    latent_coverage,
    latent_structure_residuals,
    latent_term_scales,
    lift_floor,
    min_m_angle,
    nominal_latent_terms,
    open_loop_prediction,
    pca_reconstruction_rmse,
    projection_identities,
    projection_matrices,
    reconstruction_rmse,
    riemannian_angles,
    rollout_errors,
)
from rolnn.evaluation.claims import Claim, verdict
from rolnn.evaluation.dynamics import (
    acceleration_check,
    dynamics_summary,
    gravity_check,
    learned_terms,
    nominal_terms,
    prediction_check,
)
from rolnn.evaluation.iss import iss_measurement
from rolnn.evaluation.statistics import error_statistics, fmt_value, settling_time

__all__ = [
    "Claim", "acceleration_check", "displacement_agreement", "dynamics_summary", "energy_balance", "error_statistics",
    "feedforward_error", "fmt_value", "gravity_check", "iss_measurement", "latent_coverage",
    "latent_structure_residuals", "latent_term_scales", "learned_terms", "lift_floor", "min_m_angle",
    "nominal_latent_terms", "nominal_terms", "open_loop_prediction", "prediction_check", "pca_reconstruction_rmse",
    "projection_identities", "projection_matrices", "reconstruction_rmse", "riemannian_angles", "rollout_errors",
    "settling_time", "verdict",
]
