"""The augmented pendulum's settings (DESIGN section 3, App. datasets-models-pendulum): parameters and named
variants, data sets, tracking circles, gains and the chapters' scale; every decision we took where the paper is
silent is marked. Paper references are to ``shared/paper`` (labels as in the LaTeX source).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from rolnn.core.training import DT
from rolnn.systems.base import Scale

GRAVITY: float = 9.81


@dataclass(frozen=True)
class PendulumParams:
    """Parameters of our augmented pendulum (DESIGN section 3; the benchmark's are not public).

    3-link planar pendulum of uniform rods hanging from the origin, swinging in the x-z plane,
    relative hinge angles (q_pend = 0 hangs straight down). Fully decoupled from it, a horizontal
    planar mesh of 6 point masses on a 2 x 3 grid, each tied to a fixed anchor and to its grid
    neighbours by linear (small-displacement) springs acting separately in x and y.
    """

    link_lengths: tuple[float, float, float] = (1.0, 0.8, 0.6)
    link_masses: tuple[float, float, float] = (1.0, 0.8, 0.6)
    pend_damping: float = 0.1
    gravity: float = GRAVITY
    mesh_mass: float = 0.2
    mesh_anchor_stiffness: float = 20.0
    mesh_coupling_stiffness: float = 10.0
    mesh_damping: float = 0.01
    mesh_spacing: float = 0.3
    # observation map q = h(q_aug) (DESIGN section 3)
    eps: float = 0.4
    """Amplitude of the nonlinear chart of the pendulum block: y_pend = q_pend + (eps/2) sin(3 S q_pend)."""
    coupling: float = 0.0
    """Amplitude with which the pendulum enters the observed mesh coordinates, y_ms = q_ms + coupling tanh(W q_pend):
    0 for the ``paper`` variant (block-diagonal h), 0.4 for ``coupled`` (see :data:`PENDULUM_VARIANTS`)."""
    map_seed: int = 7
    full_rotation: bool = False
    """False: the random rotation R acts on the 12 mesh coordinates only, so that the first three
    observed coordinates stay (perturbed) pendulum angles and the paper's per-coordinate PD gains
    keep their meaning. True: R is a random rotation of all of R^15 (DESIGN's prototype)."""

    def __post_init__(self) -> None:
        for name in ("link_lengths", "link_masses"):
            vals = getattr(self, name)
            if len(vals) != 3 or any((not math.isfinite(v)) or v <= 0 for v in vals):
                raise ValueError(f"PendulumParams.{name} must be 3 positive finite numbers, got {vals}")
        for name in ("pend_damping", "mesh_damping"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"PendulumParams.{name} must be >= 0, got {v}")
        for name in ("mesh_mass", "mesh_anchor_stiffness", "mesh_spacing", "gravity"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"PendulumParams.{name} must be > 0, got {v}")
        if not math.isfinite(self.mesh_coupling_stiffness) or self.mesh_coupling_stiffness < 0:
            raise ValueError("PendulumParams.mesh_coupling_stiffness must be >= 0")
        if not math.isfinite(self.eps) or not 0 <= self.eps <= 1:
            raise ValueError(f"PendulumParams.eps must lie in [0, 1], got {self.eps}")
        if not math.isfinite(self.coupling) or not 0 <= self.coupling <= 1:
            raise ValueError(f"PendulumParams.coupling must lie in [0, 1], got {self.coupling}")

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def variant(self) -> str:
        """The name of the preset these parameters equal ("paper", "coupled"), or "custom"."""
        for name, preset in PENDULUM_VARIANTS.items():
            if preset == self:
                return name
        return "custom"


PENDULUM_VARIANTS: dict[str, PendulumParams] = {
    "paper": PendulumParams(coupling=0.0),
    "coupled": PendulumParams(coupling=0.4),
}
"""The two augmented pendulums of DESIGN section 3. ``paper`` (the default): block-diagonal h, as the paper's
text implies (the linear embedding (I_3 0)^T is M-orthogonal). ``coupled``: the pendulum also enters every
observed mesh coordinate, our first benchmark, kept as a stress test."""


PENDULUM_RUNS: dict[str, str] = {"paper": "pendulum", "coupled": "pendulum_coupled"}
"""The committed training run (folder of data/checkpoints/) of each variant."""


def pendulum_params(variant: str = "paper") -> PendulumParams:
    """The parameters of a named variant of the augmented pendulum (``"paper"`` or ``"coupled"``)."""
    if variant not in PENDULUM_VARIANTS:
        raise ValueError(f"unknown pendulum variant {variant!r}; choose one of {sorted(PENDULUM_VARIANTS)}")
    return PENDULUM_VARIANTS[variant]


# Mesh topology: masses on a 2 x 3 grid, index = row * 3 + col.
MESH_GRID: tuple[int, int] = (2, 3)


MESH_EDGES: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (3, 4), (4, 5), (0, 3), (1, 4), (2, 5))


# ----------------------------------------------------------------------------- data sets
DEG = math.pi / 180.0


@dataclass(frozen=True)
class SamplingRanges:
    """Sampling ranges of App. datasets-models-pendulum (DESIGN section 3; "degrees" read as radians)."""

    q_pend0: float = math.pi / 2  # |q_pend(0)| <= pi/2 rad
    qd_pend0: float = 23 * DEG  # |qdot_pend(0)| <= 23 deg/s
    q_ms0: float = 1e-2  # m
    qd_ms0: float = 2e-3  # m/s
    sine_amp_pend: tuple[float, float] = (1 * DEG, 40 * DEG)
    sine_freq_pend: tuple[float, float] = (0.1, 3.0)
    sine_amp_ms: tuple[float, float] = (-1e-2, 1e-2)
    sine_freq_ms: tuple[float, float] = (0.2, 3.0)


@dataclass(frozen=True)
class DataSettings:
    """A data set of App. datasets-models-pendulum: unforced, regulation and sine-tracking runs."""

    n_unforced: int = 10
    n_regulation: int = 10
    n_tracking: int = 10
    duration: float = 5.0
    dt: float = DT
    seed: int = 0
    ranges: SamplingRanges = field(default_factory=SamplingRanges)

    def __post_init__(self) -> None:
        for name in ("n_unforced", "n_regulation", "n_tracking"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"DataSettings.{name} must be a non-negative int, got {v!r}")
        if self.n_unforced + self.n_regulation + self.n_tracking == 0:
            raise ValueError("DataSettings asks for zero trajectories")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"DataSettings.duration must be > 0, got {self.duration}")
        if not (math.isfinite(self.dt) and 0 < self.dt <= 0.01):
            raise ValueError(f"DataSettings.dt must lie in (0, 0.01] s, got {self.dt}")
        if self.duration < self.dt:
            raise ValueError("DataSettings.duration is shorter than one time step")

    @property
    def n_trajectories(self) -> int:
        return self.n_unforced + self.n_regulation + self.n_tracking

    def to_dict(self) -> dict:
        return asdict(self)


TRAIN_SET = DataSettings()
"""The paper's training set: 10 unforced + 10 regulation + 10 sine-tracking runs of 5 s."""


TEST_SET = DataSettings(n_unforced=4, n_regulation=3, n_tracking=3, seed=1)
"""Our held-out test set (10 trajectories, another seed) for evaluation and the angle histogram."""


VALIDATION_SET = DataSettings(n_unforced=4, n_regulation=3, n_tracking=3, seed=2)
"""Held-out validation data (10 trajectories, a third seed): where recipes and settings are chosen (the recipe
study of issue 30), so that the test set of the chapters stays untouched."""


QUICK_TRAIN_SET = DataSettings(n_unforced=2, n_regulation=2, n_tracking=2, duration=2.0)


QUICK_TEST_SET = DataSettings(n_unforced=1, n_regulation=1, n_tracking=1, duration=2.0, seed=1)


QUICK_VALIDATION_SET = DataSettings(n_unforced=1, n_regulation=1, n_tracking=1, duration=2.0, seed=2)


VALIDATION_CONTROL_SEED = 100
"""The seed of the validation control problems (set points, circles) on which recipes are compared: the chapters
draw their test problems with seed 0 (and the seed study with 1, 2)."""


@dataclass(frozen=True)
class PendulumScale(Scale):
    """The size of the pendulum chapters (resolved once from a notebook's ``quick`` and passed down): the training
    and test data sets, the durations [s] of the example run (ch. 01), of the control runs (ch. 03, 04), of each
    consecutive set point (ch. 03) and of the ISS runs (ch. 05), caps on the chapters' trial counts (None: the
    chapter's ``n_trials``), ``demo_epochs`` > 0 for chapter 02 to train a small demo run instead of only
    reading the committed one, and the validation set (where recipes are chosen)."""

    train_set: DataSettings = TRAIN_SET
    test_set: DataSettings = TEST_SET
    example_duration: float = 5.0
    control_duration: float = 5.0
    segment: float = 3.0
    iss_duration: float = 5.0
    regulation_trials: int | None = None
    tracking_trials: int | None = None
    demo_epochs: int = 0
    validation_set: DataSettings = VALIDATION_SET

    def trials(self, n_trials: int, task: str = "regulation") -> int:
        """The trial count of a chapter asking for ``n_trials`` of ``task`` ("regulation" or "tracking")."""
        cap = {"regulation": self.regulation_trials, "tracking": self.tracking_trials}[task]
        return n_trials if cap is None else min(cap, n_trials)


PAPER_SCALE = PendulumScale("paper")
QUICK_SCALE = PendulumScale("quick", QUICK_TRAIN_SET, QUICK_TEST_SET, example_duration=2.0, control_duration=1.5,
                            segment=1.0, iss_duration=1.0, regulation_trials=3, tracking_trials=2, demo_epochs=2,
                            validation_set=QUICK_VALIDATION_SET)


def pendulum_scale(quick: bool = False) -> PendulumScale:
    """The pendulum chapters' scale from their ``quick`` parameter."""
    return QUICK_SCALE if quick else PAPER_SCALE


# ----------------------------------------------------------------------------- tracking references
@dataclass(frozen=True)
class CircleRanges:
    """The paper's tracking circles (App. datasets-models-pendulum): centre x, z in the hinge frame [m], radius
    [m], frequency [Hz]; and ours: the workspace margin, the null-space posture gain of the IK (1/s; 0 is the
    paper's min-norm J^+ xd, which drifts, see rolnn.systems.pendulum.tasks.task_space_to_joints), the largest
    fraction of a reference's states allowed outside the tracked model's latent box (1 switches the test off; the
    goal of the paper-benchmark issue: 95 % inside) and the number of draws allowed before giving up (circles whose
    joint reference leaves the training data, or whose states leave the latent box, are drawn again)."""

    centre_x: tuple[float, float] = (0.5, 1.0)
    centre_z: tuple[float, float] = (-1.0, 1.0)
    radius: tuple[float, float] = (0.25, 0.8)
    frequency: tuple[float, float] = (0.5, 3.0)
    reach_margin: float = 0.97
    posture_gain: float = 5.0
    max_latent_outside: float = 0.05
    max_draws: int = 400


CIRCLES = CircleRanges()


# ----------------------------------------------------------------------------- gains
# Model-free PD baseline, regulation (App. datasets-models-pendulum).
REG_PD_KP: tuple[float, ...] = (25.0, 15.0, 10.0) + (1.5,) * 12


REG_PD_KD: tuple[float, ...] = (2.0, 1.5, 1.0) + (0.15,) * 12


# Model-free PD baseline and hybrid controller, tracking.
TRACK_PD_KP: tuple[float, ...] = (150.0, 100.0, 50.0) + (1.5,) * 12


TRACK_PD_KD: tuple[float, ...] = (6.0, 2.0, 2.0) + (0.1,) * 12


# Gains of the PD+ law with the exact model that generates the controlled training runs: the paper does
# not give them; we use its PD gains of the same scenario (regulation runs: regulation gains,
# sine-tracking runs: tracking gains), applied on the physical (augmented) DoFs.
DATA_GAINS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "regulation": (REG_PD_KP, REG_PD_KD),
    "tracking": (TRACK_PD_KP, TRACK_PD_KD),
}


# Latent RO-LNN gains (for the control issue).
REG_LATENT_KP: tuple[float, ...] = (400.0, 1800.0, 600.0)


REG_LATENT_KD: tuple[float, ...] = (60.0, 270.0, 90.0)


TRACK_LATENT_KP: tuple[float, ...] = (300.0, 800.0, 1500.0)


TRACK_LATENT_KD: tuple[float, ...] = (30.0, 80.0, 150.0)
