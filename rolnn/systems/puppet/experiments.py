"""The puppet regulation experiment (paper Sec. experiments:monkey) on the simulated stand-in.

References: the rest states reached by new command trajectories (not in the training set), the farthest
from the initial pose (the paper's procedure, with "reachable" made concrete: reached by an admissible command
and at rest, so that u = 0 holds there). Controllers: the RO-LNN underactuated PD+ lift
(eq. underactuated_torque_reconstruction) with designed and with the paper's gains, and baselines: u = 0,
the exact open-loop replay of the command that produced the reference (an oracle: the simulation is
deterministic) and the same replay through a miscalibrated wrist (commands scaled by ``miscalibration``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from rolnn import control
from rolnn.control import ConstantReference, Diverged, design_latent_gains
from rolnn.core.model import ROLNN
from rolnn.plotting import register_style
from rolnn.systems.base import Trajectory
from rolnn.systems.puppet.bar import uses_bar_input
from rolnn.systems.puppet.config import (
    PUPPET_KD_FULL,
    PUPPET_KP_OVER_KD,
    PUPPET_PAPER_KD,
    PUPPET_PAPER_KP,
    PUPPET_U_MAX,
    PuppetRegulationSettings,
)
from rolnn.systems.puppet.scene import Puppet

LABELS = {"rolnn": "RO-LNN, designed gains"}
"""The puppet's names that say more than rolnn.plotting.CONTROLLER_STYLE (its ``rolnn`` uses the designed gains)."""


@dataclass
class Pulse:
    """u(t) = a sin^2(pi t / T) v for t < T, else 0 (v a unit vector in the bar frame) [rad/s]."""

    direction: np.ndarray
    amplitude: float
    seconds: float
    scale: float = 1.0

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        if t >= self.seconds:
            return np.zeros(3)
        return self.scale * self.amplitude * np.sin(np.pi * t / self.seconds) ** 2 * self.direction

    def to_dict(self) -> dict:
        return {"direction": self.direction.tolist(), "amplitude": self.amplitude, "seconds": self.seconds}


class ZeroInput:
    """The puppet left alone: u = 0 (3,) [rad/s] (the baseline that shows how far the puppet drifts by itself)."""

    gain_space = "none"

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return np.zeros(3)

    @classmethod
    def build(cls, reference: object, kp: object = None, kd: object = None, **_: object) -> ZeroInput:
        return cls()


class ReplayCommand:
    """Open loop: the wrist command that reached the reference, replayed (``scale`` != 1: miscalibrated), a
    :class:`Pulse` [rad/s]."""

    gain_space = "none"

    @classmethod
    def build(cls, reference: object, kp: object = None, kd: object = None, *, command: Pulse, scale: float = 1.0,
              **_: object) -> Pulse:
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive factor of the command, got {scale}")
        return dataclasses.replace(command, scale=command.scale * scale)


control.register("zero", ZeroInput)
control.register("replay", ReplayCommand)


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the chapter: the registered controller (``kind``, :data:`rolnn.control.CONTROLLERS`), its
    gains (``"designed"``: the chapter's validation choice; ``"paper"``: App. gains; None: an open-loop policy) and
    whether a replay is miscalibrated."""

    kind: str
    gains: str | None = None
    miscalibrated: bool = False


PUPPET_CONTROLLERS = {"rolnn": ControllerSpec("underactuated", "designed"),
                      "rolnn_paper_gains": ControllerSpec("underactuated", "paper"),
                      "zero": ControllerSpec("zero"), "replay": ControllerSpec("replay"),
                      "replay_miscalibrated": ControllerSpec("replay", miscalibrated=True)}
"""The chapter's controllers, by the name its tables and figures use: data the regulation runs are built from."""
CONTROLLERS = tuple(PUPPET_CONTROLLERS)
register_style("zero", "u = 0", "#7f7f7f")
register_style("replay", "open-loop replay (exact)", "#2ca02c")
register_style("replay_miscalibrated", "open-loop replay (miscalibrated wrist)", "#ff7f0e")


@dataclass
class PuppetTarget:
    """A regulation reference: the rest state (qpos (nq,), q (351,)) reached by ``command``."""

    command: Pulse
    qpos: np.ndarray
    qvel: np.ndarray
    q: np.ndarray
    distance_mm: float
    residual_speed_mm_s: float


def _n_body(puppet: Puppet, n: int | None = None) -> int:
    """The coordinates of the puppet's body in q: ``puppet.n_body``, else all of q (``n``, default ``puppet.n``) for
    a system without one (e.g. a test stand-in)."""
    return int(getattr(puppet, "n_body", puppet.n if n is None else n))


def mean_keypoint_distance(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Mean distance [mm] over the 117 keypoints between q (..., 351) and q_ref (..., 351) (broadcast)."""
    q = np.asarray(q, dtype=float)
    diff = (q - np.asarray(q_ref, dtype=float)).reshape(*q.shape[:-1], -1, 3)
    return 1e3 * np.linalg.norm(diff, axis=-1).mean(axis=-1)


def draw_pulses(n: int, seed: int, settings: PuppetRegulationSettings) -> list[Pulse]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        v = rng.normal(size=3)
        out.append(Pulse(v / np.linalg.norm(v), float(rng.uniform(*settings.amplitude)),
                         float(rng.uniform(*settings.pulse_seconds))))
    return out


def reachable_references(puppet: Puppet, settings: PuppetRegulationSettings, seed: int | None = None,
                         progress: bool = False) -> list[PuppetTarget]:
    """Simulate ``n_candidates`` new pulse commands for ``settle`` s and keep the ``n_references`` rest states
    farthest from the initial pose (farthest first)."""
    seed = settings.seed if seed is None else seed
    q0, _ = puppet.observe_state(*puppet.initial_state())
    targets = []
    for pulse in tqdm(draw_pulses(settings.n_candidates, seed, settings), desc="candidate references",
                      disable=not progress):
        tr = puppet.simulate(pulse, settings.settle, record_every=50, record_qpos=True)
        qpos, qvel = tr.meta["qpos"][-1], tr.meta["qvel"][-1]
        q, qd = puppet.observe_state(qpos, qvel)
        speed = 1e3 * float(np.linalg.norm(qd.reshape(-1, 3), axis=1).mean())
        nb = _n_body(puppet)
        targets.append(PuppetTarget(pulse, qpos, qvel, q, float(mean_keypoint_distance(q[:nb], q0[:nb])), speed))
    targets.sort(key=lambda x: -x.distance_mm)
    return targets[:settings.n_references]


def latent_gains(model: ROLNN, q_data: np.ndarray, kd_full: float = PUPPET_KD_FULL,
                 kp_over_kd: float = PUPPET_KP_OVER_KD) -> tuple[np.ndarray, np.ndarray]:
    """App. gains for the puppet: diagonal latent Kp, Kd (d,) from the pullback of kd_full * I (351 x 351)."""
    if not (np.isfinite(kd_full) and kd_full > 0 and np.isfinite(kp_over_kd) and kp_over_kd > 0):
        raise ValueError(f"kd_full and kp_over_kd must be positive, got {kd_full}, {kp_over_kd}")
    return design_latent_gains(model, q_data, kd_full * np.eye(model.n), kp_over_kd)


def make_puppet_controller(name: str, model: ROLNN, target: PuppetTarget, gains: tuple[np.ndarray, np.ndarray],
                           settings: PuppetRegulationSettings, u_max: float | None = PUPPET_U_MAX) -> object:
    """The chapter's controller ``name`` (:data:`PUPPET_CONTROLLERS`: which registered controller, which gains,
    which options) for ``target``, built by the registry (:func:`rolnn.control.make_controller`); for a bar-angle
    model the underactuated lift is :class:`~rolnn.systems.puppet.bar.BarAngleLatentPDPlus`."""
    if name not in PUPPET_CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose from {CONTROLLERS}")
    spec = PUPPET_CONTROLLERS[name]
    kp, kd = {"designed": gains, "paper": (PUPPET_PAPER_KP, PUPPET_PAPER_KD), None: (None, None)}[spec.gains]
    if kp is not None:
        kp, kd = np.diag(kp), np.diag(kd)
    options: dict = {"u_max": u_max} if spec.kind == "underactuated" else {}
    if spec.kind == "replay":
        options = {"command": target.command, "scale": settings.miscalibration if spec.miscalibrated else 1.0}
    kind = "underactuated_bar" if spec.kind == "underactuated" and uses_bar_input(model) else spec.kind
    return control.make_controller(kind, ConstantReference(target.q), kp, kd, model=model, **options)


@dataclass
class PuppetRun:
    name: str
    traj: Trajectory
    distance_mm: np.ndarray  # (T,)
    saturated_fraction: float | None = None
    error: str | None = None


@dataclass
class PuppetRegulation:
    targets: list[PuppetTarget]
    runs: list[dict[str, PuppetRun]]  # per target, by controller
    gains: tuple[np.ndarray, np.ndarray]
    settings: PuppetRegulationSettings
    seconds: dict[str, float] = field(default_factory=dict)


def run_puppet_regulation(puppet: Puppet, model: ROLNN, targets: list[PuppetTarget],
                          gains: tuple[np.ndarray, np.ndarray], settings: PuppetRegulationSettings,
                          controllers: tuple[str, ...] = CONTROLLERS, u_max: float | None = PUPPET_U_MAX,
                          progress: bool = True) -> PuppetRegulation:
    """Regulate from the initial pose to each target for ``settings.duration`` s with each controller. A run
    that diverges is kept with its error message and an all-NaN trajectory."""
    seconds: dict[str, float] = {}
    runs: list[dict[str, PuppetRun]] = [{} for _ in targets]
    steps = int(round(settings.duration / puppet.params.timestep))
    jobs = [(k, name) for k in range(len(targets)) for name in controllers]
    for k, name in tqdm(jobs, desc="puppet regulation", disable=not progress):
        target = targets[k]
        ctrl = make_puppet_controller(name, model, target, gains, settings, u_max)
        t0 = time.perf_counter()
        error = None
        try:
            traj = puppet.simulate(ctrl, settings.duration, record_every=settings.record_every, record_qpos=True)
        except Diverged as exc:  # a malformed controller (ValueError) is a bug and propagates
            error = str(exc)
            n = steps // settings.record_every
            nan = np.full((n, puppet.n), np.nan)
            traj = Trajectory(t=np.arange(n) * puppet.params.timestep * settings.record_every, q=nan, qd=nan,
                              qdd=nan, tau=np.full((n, 3), np.nan), meta={})
        seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - t0
        sat = getattr(ctrl, "saturated", None)
        nb = _n_body(puppet)
        runs[k][name] = PuppetRun(name, traj, mean_keypoint_distance(traj.q[:, :nb], target.q[:nb]),
                                  None if sat is None else sat / steps, error)
    return PuppetRegulation(targets, runs, gains, settings, seconds)


def time_to_fraction(t: np.ndarray, distance: np.ndarray, fraction: float = 0.2) -> float | None:
    """First time [s] the distance falls to ``fraction`` of its initial value (None if never)."""
    hit = np.flatnonzero(distance <= fraction * distance[0])
    return float(t[hit[0]]) if hit.size else None


def regulation_summary(result: PuppetRegulation, final_window: float = 1.0) -> list[dict]:
    """Per target: the reference (command, distance from the initial pose) and per controller the initial and
    final mean keypoint distance [mm] (final: mean over the last ``final_window`` s), the time to 20 % of the
    initial distance, the final |u| [rad/s], the fraction of saturated steps, and a divergence message."""
    out = []
    for target, runs in zip(result.targets, result.runs, strict=True):
        entry = {"command": target.command.to_dict(), "distance_from_initial_mm": target.distance_mm,
                 "residual_speed_mm_s": target.residual_speed_mm_s, "controllers": {}}
        for name, run in runs.items():
            t = run.traj.t
            tail = t >= t[-1] - final_window
            d = run.distance_mm
            diverged = run.error is not None
            entry["controllers"][name] = {
                "initial_mm": float(d[0]) if not diverged else float(target.distance_mm),
                "final_mm": None if diverged else float(np.mean(d[tail])),
                "min_mm": None if diverged else float(np.min(d)),
                "time_to_20pct_s": None if diverged else time_to_fraction(t, d),
                "final_abs_u": None if diverged else float(np.linalg.norm(run.traj.tau[-1])),
                "saturated_fraction": run.saturated_fraction,
                "diverged": diverged, "error": run.error,
            }
        out.append(entry)
    return out


# ----------------------------------------------------------------------------- checks of the learned input model
def choose_gain_scale(puppet: Puppet, model: ROLNN, q_train: np.ndarray, settings: PuppetRegulationSettings,
                      grid: tuple[float, ...], progress: bool = False, targets: list | None = None
                      ) -> tuple[float, dict]:
    """App. gains on validation data only: regulate to the references of ``settings.validation_seed`` with the
    designed gains of each scale k of ``grid`` and pick the k of the lowest median final distance (a diverged run
    disqualifies its k). An empty grid (or none that converges) gives the default :data:`PUPPET_KD_FULL`. Returns
    k and the sweep, k -> final distances [mm] (None: diverged) and their median. ``targets``: the validation
    references, where already drawn."""
    sweep: dict[float, dict] = {}
    if grid:
        if targets is None:
            targets = reachable_references(puppet, settings, seed=settings.validation_seed)
        for k in grid:
            res = run_puppet_regulation(puppet, model, targets, latent_gains(model, q_train, k), settings,
                                        controllers=("rolnn",), progress=progress)
            finals = [e["controllers"]["rolnn"]["final_mm"] for e in regulation_summary(res)]
            sweep[k] = {"final_mm": finals, "median_final_mm": None if None in finals else float(np.median(finals))}
    scored = {k: v["median_final_mm"] for k, v in sweep.items() if v["median_final_mm"] is not None}
    return (min(scored, key=scored.get) if scored else PUPPET_KD_FULL), sweep


def chosen_on_validation(kd_full: float, sweep: dict) -> bool:
    """Whether :func:`choose_gain_scale` picked ``kd_full`` from its validation sweep (not the default)."""
    return kd_full in sweep and sweep[kd_full]["median_final_mm"] is not None


def gains_record(kd_full: float, sweep: dict, kp: np.ndarray, kd: np.ndarray) -> dict:
    """The chapter's gains for results/puppet.json: the designed ones (k, whether chosen on validation, Kp, Kd),
    the paper's, the wrist's velocity limit and the validation sweep."""
    return {"designed": {"kd_full": kd_full, "chosen_on_validation": chosen_on_validation(kd_full, sweep),
                         "at_grid_edge": at_grid_edge(kd_full, sweep), "Kp": kp.tolist(), "Kd": kd.tolist()},
            "paper": {"Kp": list(PUPPET_PAPER_KP), "Kd": list(PUPPET_PAPER_KD)},
            "u_max": PUPPET_U_MAX, "sweep": {str(k): v for k, v in sweep.items()}}


def frame_states(run: PuppetRun, times: list[float], timestep: float, record_every: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The MuJoCo states (len(times), nq) and keypoints (len(times), n) of a regulation run at ``times`` [s]."""
    qpos = run.traj.meta["qpos"]
    idx = [min(len(qpos) - 1, int(round(tt / (timestep * record_every)))) for tt in times]
    return qpos[idx], run.traj.q[[min(len(run.traj.q) - 1, i) for i in idx]]


def at_grid_edge(k: float, sweep: dict) -> bool:
    """Whether ``k`` is the smallest or the largest scale of the validation sweep."""
    return bool(sweep) and k in (min(sweep), max(sweep))


