"""The puppet's settings (Sec. experiments:monkey): the paper's gains and our gain design, the checks of the learned
input, the regulation experiment and the chapter's scale. Paper references are to ``shared/paper``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from rolnn.systems.base import Scale

# ----------------------------------------------------------------------------- puppet (Sec. experiments:monkey)
PUPPET_PAPER_KP: tuple[float, ...] = (0.36, 0.036, 0.03, 0.24, 1.8, 0.024)


PUPPET_PAPER_KD: tuple[float, ...] = (0.036, 0.0036, 0.003, 0.024, 0.18, 0.0024)


# Our latent scaling differs from the authors', so the latent gains are designed as App. gains describes: the
# median pullback d phi^T (k I) d phi of an isotropic keypoint-space damping k over the training data gives Kd
# (its eigenvalues, ascending), and Kp = PUPPET_KP_OVER_KD * Kd, the ratio of the paper's puppet gains.
PUPPET_KD_FULL: float = 1.0  # the default; the puppet chapter picks k from the grid on validation references


PUPPET_KD_FULL_GRID: tuple[float, ...] = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
"""The validation grid of the gain scale k. Until December 15 it was 0.03-3, and the chapter chose an edge of it
(3 with the eigenvalue design, 0.03 with the per-axis one): extended by a decade on each side so that a choice can
be interior (if an edge is chosen again, the chapter says so: rolnn.systems.puppet.experiments.at_grid_edge)."""


PUPPET_KP_OVER_KD: float = 10.0


PUPPET_U_MAX: float = 1.5
"""Velocity limit of the robot's wrist [rad/s]: twice the command amplitude of the training data."""


# Checks of the learned input model (rolnn.systems.puppet.checks.actuation_check / prediction_check): constant
# step commands +-a e_i held for PUPPET_STEP_SECONDS from rest, and open-loop predictions of the reference
# pulses, scored at these horizons [s].
PUPPET_STEP_AMPLITUDE: float = 0.5


PUPPET_STEP_SECONDS: float = 0.25


PUPPET_PREDICTION_HORIZONS: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0)


@dataclass(frozen=True)
class PuppetRegulationSettings:
    """The regulation experiment: references are the rest states reached by new (unseen) commands, smooth
    pulses u(t) = a sin^2(pi t / T) v for t < T (random unit v, a, T), then u = 0 until ``settle`` s; the
    ``n_references`` farthest (mean keypoint distance) from the initial pose out of ``n_candidates`` are kept.
    ``validation_seed`` draws the references on which the gain scale is chosen. Each regulation run lasts
    ``duration`` s (equal to ``settle``, so that the exact open-loop replay ends at its reference)."""

    n_references: int = 3
    n_candidates: int = 12
    seed: int = 3
    validation_seed: int = 11
    amplitude: tuple[float, float] = (0.4, 0.8)
    pulse_seconds: tuple[float, float] = (1.0, 3.0)
    settle: float = 12.0
    duration: float = 12.0
    record_every: int = 10
    miscalibration: float = 0.9

    def __post_init__(self) -> None:
        if not (isinstance(self.n_references, int) and 1 <= self.n_references <= self.n_candidates):
            raise ValueError(f"need 1 <= n_references <= n_candidates, got {self.n_references}, {self.n_candidates}")
        for name in ("settle", "duration"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PuppetRegulationSettings.{name} must be > 0 s, got {v}")
        for name in ("amplitude", "pulse_seconds"):
            lo, hi = getattr(self, name)
            if not (0 < lo <= hi):
                raise ValueError(f"PuppetRegulationSettings.{name} must be a range 0 < lo <= hi, got {(lo, hi)}")
        if self.pulse_seconds[1] > self.settle:
            raise ValueError("the pulses must end before the settling time")
        if not (isinstance(self.record_every, int) and self.record_every >= 1):
            raise ValueError(f"record_every must be a positive int, got {self.record_every!r}")
        if not (0 < self.miscalibration <= 2):
            raise ValueError(f"miscalibration must lie in (0, 2], got {self.miscalibration}")

    def to_dict(self) -> dict:
        return asdict(self)


PUPPET_REGULATION = PuppetRegulationSettings()


QUICK_PUPPET_REGULATION = PuppetRegulationSettings(n_references=1, n_candidates=2, pulse_seconds=(1.0, 2.0),
                                                   duration=3.0, settle=3.0)


def puppet_regulation(quick: bool = False) -> PuppetRegulationSettings:
    return QUICK_PUPPET_REGULATION if quick else PUPPET_REGULATION


@dataclass(frozen=True)
class PuppetScale(Scale):
    """The size of the puppet chapter: the regulation settings, every ``combos_every``-th command run of the data
    chapter, the validation grid of the gain scale k (empty: the default :data:`PUPPET_KD_FULL`) and whether the
    step-response check is repeated on every committed snapshot of the run (``snapshot_scan``)."""

    regulation: PuppetRegulationSettings = PUPPET_REGULATION
    combos_every: int = 1
    gain_grid: tuple[float, ...] = PUPPET_KD_FULL_GRID
    snapshot_scan: bool = True


PAPER_SCALE = PuppetScale("paper")
QUICK_SCALE = PuppetScale("quick", QUICK_PUPPET_REGULATION, combos_every=6, gain_grid=(), snapshot_scan=False)


def puppet_scale(quick: bool = False) -> PuppetScale:
    """The chapter's scale from its ``quick`` parameter (resolved once, then passed down)."""
    return QUICK_SCALE if quick else PAPER_SCALE
