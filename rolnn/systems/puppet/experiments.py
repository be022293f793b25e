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
import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from rolnn import control
from rolnn.control import ConstantReference, Diverged, design_latent_gains
from rolnn.core.checkpoints import available_snapshots, snapshot_epoch
from rolnn.core.model import ROLNN, load_pretrained
from rolnn.evaluation import displacement_agreement, latent_term_scales, open_loop_prediction
from rolnn.plotting import controller_label
from rolnn.systems.base import Trajectory
from rolnn.systems.puppet.config import (
    PUPPET_KD_FULL,
    PUPPET_KP_OVER_KD,
    PUPPET_PAPER_KD,
    PUPPET_PAPER_KP,
    PUPPET_PREDICTION_HORIZONS,
    PUPPET_STEP_AMPLITUDE,
    PUPPET_STEP_SECONDS,
    PUPPET_U_MAX,
    PuppetRegulationSettings,
)
from rolnn.systems.puppet.data import PuppetDataset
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
    which options) for ``target``, built by the registry (:func:`rolnn.control.make_controller`)."""
    if name not in PUPPET_CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose from {CONTROLLERS}")
    spec = PUPPET_CONTROLLERS[name]
    kp, kd = {"designed": gains, "paper": (PUPPET_PAPER_KP, PUPPET_PAPER_KD), None: (None, None)}[spec.gains]
    if kp is not None:
        kp, kd = np.diag(kp), np.diag(kd)
    options: dict = {"u_max": u_max} if spec.kind == "underactuated" else {}
    if spec.kind == "replay":
        options = {"command": target.command, "scale": settings.miscalibration if spec.miscalibrated else 1.0}
    return control.make_controller(spec.kind, ConstantReference(target.q), kp, kd, model=model, **options)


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
STEP_LABELS = ("+x", "-x", "+y", "-y", "+z", "-z")


def step_commands(amplitude: float = PUPPET_STEP_AMPLITUDE) -> np.ndarray:
    """The 6 constant step commands +-a e_i (bar frame) [rad/s], (6, 3), in the order of STEP_LABELS."""
    if not (np.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude must be > 0 rad/s, got {amplitude}")
    return np.stack([s * amplitude * e for e in np.eye(3) for s in (1.0, -1.0)])


def step_response_runs(puppet: Puppet, starts: list[tuple[np.ndarray, np.ndarray]],
                       amplitude: float = PUPPET_STEP_AMPLITUDE, seconds: float = PUPPET_STEP_SECONDS
                       ) -> dict[str, np.ndarray]:
    """Simulate, from each start (qpos, qvel), u = 0 and each of the 6 step commands (:func:`step_commands`)
    held for ``seconds``, sampled every physics step up to t = ``seconds`` included. Returns q, qd (S, 7, K, n),
    u (S, 7, K, 3) (index 0: u = 0, then the commands in the order of STEP_LABELS) and the commands (6, 3)."""
    if not starts:
        raise ValueError("give at least one start state (qpos, qvel)")
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be > 0, got {seconds}")
    cmds = step_commands(amplitude)
    dt = puppet.params.timestep
    out: dict[str, list] = {"q": [], "qd": [], "u": []}
    for start in starts:
        runs = [puppet.simulate(lambda t, q, qd, c=c: c, seconds + dt, record_every=1, initial=start)
                for c in np.vstack([np.zeros(3), cmds])]
        for key, attr in (("q", "q"), ("qd", "qd"), ("u", "tau")):
            out[key].append(np.stack([getattr(r, attr) for r in runs]))
    q = np.stack(out["q"])
    return {"q": q, "qd": np.stack(out["qd"]), "u": np.stack(out["u"]), "commands": cmds,
            "dt": dt, "seconds": seconds, "n_body": _n_body(puppet, q.shape[-1])}


def actuation_agreement(model: ROLNN, runs: dict[str, np.ndarray], min_effect_mm: float = 0.01
                        ) -> dict[str, np.ndarray]:
    """The RO-LNN's response to each step command against the simulation (runs from :func:`step_response_runs`):
    the *input effect* at the end, the run under the command minus the run under u = 0 from the same start (which
    removes the drift of either, e.g. a rest state that is no equilibrium of the learned model), compared with
    :func:`rolnn.evaluation.displacement_agreement` in keypoint space (phi of the latent rollout against q; scale
    free) and in the latent space (the rollout against rho(q)). Returns cos, ratio, latent_cos, latent_ratio
    (starts, 6), the true input effect [mm] (starts, 6) and the model's drift under u = 0 against the true one
    [mm] (starts,). Where the true effect is below ``min_effect_mm`` (a command that does not move the puppet,
    e.g. a yaw of the bar while only the string on its axis is taut) the direction is undefined: NaN. Everything
    is scored on the puppet's body (the first ``runs["n_body"]`` coordinates; the bar points, where observed, are
    left out: they move with the command whatever the model knows of the strings)."""
    s, c, k, n = runs["q"].shape
    nb = int(runs.get("n_body", n))
    pred = open_loop_prediction(model, runs["q"].reshape(s * c, k, n), runs["qd"].reshape(s * c, k, n),
                                runs["u"].reshape(s * c, k, -1), runs["dt"])
    q_pred = pred["q_pred"][:, -1].reshape(s, c, n)[..., :nb]
    z_pred, z_true = pred["z_pred"][:, -1].reshape(s, c, -1), pred["z_true"][:, -1].reshape(s, c, -1)
    q_true = runs["q"][:, :, -1, :nb]
    flat = lambda x: x.reshape(s * (c - 1), -1)  # noqa: E731
    kp = displacement_agreement(flat(q_true[:, 1:] - q_true[:, :1]), flat(q_pred[:, 1:] - q_pred[:, :1]))
    lat = displacement_agreement(flat(z_true[:, 1:] - z_true[:, :1]), flat(z_pred[:, 1:] - z_pred[:, :1]))
    shape = (s, c - 1)
    effect = mean_keypoint_distance(q_true[:, 1:], q_true[:, :1])
    moved = (effect >= min_effect_mm).ravel()
    for d in (kp, lat):
        for key in d:
            d[key] = np.where(moved, d[key], np.nan)
    q0_pred = pred["q_pred"][:, 0].reshape(s, c, n)[:, 0, :nb]
    return {"cos": kp["cos"].reshape(shape), "ratio": kp["ratio"].reshape(shape),
            "latent_cos": lat["cos"].reshape(shape), "latent_ratio": lat["ratio"].reshape(shape),
            "effect_mm": effect,
            "model_drift_mm": mean_keypoint_distance(q_pred[:, 0], q0_pred),
            "true_drift_mm": mean_keypoint_distance(q_true[:, 0], runs["q"][:, 0, 0, :nb])}


def actuation_check(puppet: Puppet, model: ROLNN, starts: list[tuple[np.ndarray, np.ndarray]],
                    amplitude: float = PUPPET_STEP_AMPLITUDE, seconds: float = PUPPET_STEP_SECONDS
                    ) -> dict[str, np.ndarray]:
    """Does the learned model know what the wrist does? :func:`step_response_runs` then
    :func:`actuation_agreement`. The underactuated lift relies on this input-to-state map: a cosine near 0 or
    below means the model expects a command to move the puppet in an unrelated or the opposite direction. The
    simulated step runs are returned under ``runs`` (to score other models on the same runs)."""
    runs = step_response_runs(puppet, starts, amplitude, seconds)
    return {**actuation_agreement(model, runs), "commands": runs["commands"], "runs": runs}


def actuation_summary(check: dict[str, np.ndarray]) -> dict[str, float | int]:
    """Summary of :func:`actuation_agreement` over the commands that move the puppet (the scored cells): their
    number, the median keypoint and latent cosines, the fraction of keypoint cosines above 0.5 and the median
    length ratio."""
    ok = ~np.isnan(check["cos"])
    if not ok.any():
        raise ValueError("no step command moved the puppet: nothing to score")
    return {"n_scored": int(ok.sum()), "median_cos": float(np.median(check["cos"][ok])),
            "fraction_cos_above_0.5": float(np.mean(check["cos"][ok] > 0.5)),
            "median_latent_cos": float(np.nanmedian(check["latent_cos"][ok])),
            "median_ratio": float(np.median(check["ratio"][ok]))}


def prediction_check(puppet: Puppet, model: ROLNN, commands: list[object], duration: float,
                     horizons: tuple[float, ...] = PUPPET_PREDICTION_HORIZONS) -> dict[str, np.ndarray]:
    """Open-loop prediction of new commands (e.g. the pulses that made the references) from the initial pose:
    the mean keypoint distance [mm] between the decoded RO-LNN rollout and the simulation, and how far the
    simulated puppet has moved from its start, at each horizon <= ``duration`` (commands (C,), arrays (C, H)),
    and both as curves every 10 ms (``t`` (T,), ``*_curve_mm`` (C, T)). An error below the motion means the
    model predicts part of the response."""
    dt = puppet.params.timestep
    horizons = tuple(h for h in horizons if h <= duration + 1e-12)
    if not commands or not horizons:
        raise ValueError("give at least one command and one horizon <= duration")
    runs = [puppet.simulate(c, duration + dt, record_every=1) for c in commands]  # samples up to t = duration
    q, qd, u = (np.stack([getattr(r, k) for r in runs]) for k in ("q", "qd", "tau"))
    pred = open_loop_prediction(model, q, qd, u, dt)
    idx = [min(q.shape[1] - 1, int(round(h / dt))) for h in horizons]
    nb = _n_body(puppet)
    err = mean_keypoint_distance(pred["q_pred"][..., :nb], q[..., :nb])
    motion = mean_keypoint_distance(q[..., :nb], q[:, :1, :nb])
    every = max(1, int(round(0.01 / dt)))
    return {"horizons_s": np.asarray(horizons), "error_mm": err[:, idx], "motion_mm": motion[:, idx],
            "initial_error_mm": err[:, 0], "t": runs[0].t[::every], "error_curve_mm": err[:, ::every],
            "motion_curve_mm": motion[:, ::every]}


# ----------------------------------------------------------------------------- the chapter's procedure (06_puppet)
def data_summary(puppet: Puppet, data: PuppetDataset) -> dict:
    """The command runs of the data chapter: the largest mean keypoint distance from the start [mm] (and the run
    and sample where it occurs), the PCA components for 99 % of the motion's variance, and the error [mm] of the
    4 Hz recording interpolated to the training rate against the 100 Hz simulation (mean, 99th percentile, max)."""
    q_native = data.q_native.astype(float)
    n_runs, k = q_native.shape[:2]
    dist = mean_keypoint_distance(q_native, q_native[:1, :1])  # (runs, T) from the common settled start
    r_far, k_far = np.unravel_index(np.argmax(dist), dist.shape)
    t_fine = data.t_native[data.t_native <= data.t_rec[-1]]
    q_int, _, _ = data.interpolate(t_fine)
    diff = (q_int - q_native[:, : t_fine.size]).reshape(n_runs, t_fine.size, -1, 3)
    interp_err = 1e3 * np.linalg.norm(diff, axis=3)
    flat = q_native.reshape(-1, puppet.n)
    sv = np.linalg.svd(flat - flat.mean(axis=0), compute_uv=False)
    explained = np.cumsum(sv**2) / np.sum(sv**2)
    return {"n_runs": int(n_runs), "simulation_seconds": data.meta["simulation_seconds"],
            "max_mean_keypoint_distance_mm": float(dist.max()),
            "pca_components_99": int(np.searchsorted(explained, 0.99) + 1),
            "interpolation_error_mm": {"mean": float(interp_err.mean()), "p99": float(np.percentile(interp_err, 99)),
                                       "max": float(interp_err.max())},
            "nq": int(puppet.mj_model.nq), "nv": int(puppet.mj_model.nv), "n_observed": puppet.n,
            "farthest": {"run": int(r_far), "sample": int(k_far), "combo": [int(x) for x in data.combos[r_far]]}}


def model_summary(model: ROLNN, data: PuppetDataset, log: list[dict]) -> dict:
    """The trained model over the data: training hours (the log up to the model's epoch), its final loss terms,
    the median learned latent forces over the recorded data (every 4th sample), and the reconstruction [mm] of the
    100 Hz simulation (every 10th sample; mean and 95th percentile) against the motion from the initial pose."""
    q_native = data.q_native.astype(float)
    n = q_native.shape[-1]
    scales = latent_term_scales(model, data.q_rec[:, ::4], data.qd_rec[:, ::4])
    qs = torch.tensor(q_native[:, ::10].reshape(-1, n))
    qds = torch.tensor(data.qd_native[:, ::10].reshape(-1, n).astype(float))
    with torch.no_grad():
        q_rec, _ = model.project(qs, qds)
    rec_mm = mean_keypoint_distance(q_rec.numpy(), qs.numpy())
    motion_mm = mean_keypoint_distance(q_native[:, ::10], q_native[:, :1]).ravel()
    final = log[-1]
    return {"training_hours": sum(e["seconds"] for e in log) / 3600,
            "final_loss": {k: final[k] for k in ("total", "ae", "lnn_latent", "lnn_full", "weight_decay")},
            "reconstruction_mm": {"mean": float(rec_mm.mean()), "p95": float(np.percentile(rec_mm, 95))},
            "motion_mm_mean": float(motion_mm.mean()), "latent_term_scales": scales}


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


def _nan_to_none(a: np.ndarray) -> list[list[float | None]]:
    return [[None if np.isnan(v) else float(v) for v in row] for row in np.asarray(a)]


def model_checks(puppet: Puppet, model: ROLNN, targets: list[PuppetTarget], settings: PuppetRegulationSettings
                 ) -> tuple[dict, dict, dict]:
    """The checks of the learned input model from the initial pose and each reference's rest state: the step
    responses (:func:`actuation_check`) and the open-loop prediction of the references' pulses
    (:func:`prediction_check`, up to the longest horizon within ``settle``). Returns the JSON record, the
    actuation check (with its simulated ``runs``, for :func:`snapshot_scan`) and the prediction check."""
    starts = [puppet.initial_state()] + [(x.qpos, x.qvel) for x in targets]
    start_labels = ["initial pose"] + [f"reference {i + 1}" for i in range(len(targets))]
    act = actuation_check(puppet, model, starts)
    seconds = min(settings.settle, max(PUPPET_PREDICTION_HORIZONS))
    pred = prediction_check(puppet, model, [x.command for x in targets], seconds)
    record = {
        "actuation": {"amplitude": PUPPET_STEP_AMPLITUDE, "seconds": PUPPET_STEP_SECONDS,
                      "start_labels": start_labels, "command_labels": list(STEP_LABELS),
                      "cos": _nan_to_none(act["cos"]), "ratio": _nan_to_none(act["ratio"]),
                      "latent_cos": _nan_to_none(act["latent_cos"]), "effect_mm": act["effect_mm"].tolist(),
                      "model_drift_mm": act["model_drift_mm"].tolist(), "true_drift_mm": act["true_drift_mm"].tolist(),
                      **actuation_summary(act)},
        "prediction": {"seconds": seconds, "horizons_s": pred["horizons_s"].tolist(),
                       "error_mm": pred["error_mm"].tolist(), "motion_mm": pred["motion_mm"].tolist(),
                       "initial_error_mm": pred["initial_error_mm"].tolist()},
    }
    return record, act, pred


def snapshot_scan(run: str, snapshot: str, epoch: int, model: ROLNN, step_runs: dict, data: PuppetDataset,
                  snapshots: list[str] | None = None) -> list[dict]:
    """The step-response check along a training run: for each committed snapshot of ``run`` up to the chosen
    ``snapshot`` (at ``epoch``; ``snapshots``: a subset, default all), the median learned potential force over the
    data and :func:`actuation_summary` on the same simulated ``step_runs`` (a snapshot whose rollout blows up is
    recorded as diverged). Sorted by epoch."""
    out = []
    for s in snapshots if snapshots is not None else available_snapshots(run):
        e_s = snapshot_epoch(run, s)
        if e_s > epoch or (s != snapshot and e_s == epoch):
            continue
        out.append(snapshot_row(s, e_s, model if s == snapshot else load_pretrained(run, s), step_runs, data))
    return sorted(out, key=lambda e: e["epoch"])


def snapshot_row(label: str, epoch: int, model: ROLNN, step_runs: dict, data: PuppetDataset) -> dict:
    """One row of :func:`snapshot_scan`: the median learned potential force over the data and
    :func:`actuation_summary` on the simulated ``step_runs`` (``{"diverged": message}`` where the rollout blows
    up)."""
    g = latent_term_scales(model, data.q_rec[:, ::4], data.qd_rec[:, ::4])["potential"]
    try:
        row = {"median_potential_force": g, **actuation_summary(actuation_agreement(model, step_runs))}
    except FloatingPointError as exc:
        row = {"median_potential_force": g, "diverged": str(exc)}
    return {"snapshot": label, "epoch": epoch, **row}


# ----------------------------------------------------------------------------- the chapter's tables (markdown)
def regulation_table_note(settings: PuppetRegulationSettings) -> str:
    """What the columns of :func:`regulation_table` mean."""
    return (f"Final: the mean over the last 1 s of the {settings.duration:.0f} s run; first time at 20 %: the first "
            f"time the distance falls to 20 % of its initial value; saturated: the steps at the velocity limit "
            f"({PUPPET_U_MAX} rad/s); the miscalibrated replay scales the commands by {settings.miscalibration}.")


def gain_sweep_table(sweep: dict, chosen: float | None = None) -> str:
    """Markdown: final distance per validation reference for each gain scale k of :func:`choose_gain_scale`; with
    the ``chosen`` k, a sentence saying so, and whether it lies at an edge of the grid (the best k may then lie
    beyond it; below the lower edge the feedback vanishes and only the learned potential compensation remains)."""
    n = len(next(iter(sweep.values()))["final_mm"]) if sweep else 0
    rows = "\n".join(f"| {k} | {', '.join('diverged' if f is None else f'{f:.1f}' for f in v['final_mm'])} |"
                     for k, v in sweep.items())
    out = f"| k | final distance on the {n} validation references [mm] |\n|---|---|\n{rows}"
    if chosen is not None and sweep:
        if len(sweep) == 1:
            where = ", the grid's only point."
        elif chosen == min(sweep):
            where = (", the grid's lower edge: the best k may lie below it, towards k -> 0, where the feedback "
                     "vanishes and only the learned potential compensation remains.")
        elif chosen == max(sweep):
            where = ", the grid's upper edge: the best k may lie beyond it."
        else:
            where = ", inside the grid."
        out += f"\n\nChosen on these validation references: k = {chosen}{where}"
    return out


def at_grid_edge(k: float, sweep: dict) -> bool:
    """Whether ``k`` is the smallest or the largest scale of the validation sweep."""
    return bool(sweep) and k in (min(sweep), max(sweep))


def regulation_table(summary: list[dict]) -> str:
    """Markdown: per reference and controller the initial and final distance, the time to 20 %, the final |u|
    and the saturated fraction (:func:`regulation_summary`)."""
    rows = []
    for i, e in enumerate(summary):
        for name, c in e["controllers"].items():
            fin = "diverged" if c["diverged"] else f"{c['final_mm']:.1f}"
            t20 = "-" if c["time_to_20pct_s"] is None else f"{c['time_to_20pct_s']:.2f}"
            u = "-" if c["final_abs_u"] is None else f"{c['final_abs_u']:.3f}"
            sat = "-" if c["saturated_fraction"] is None else f"{100 * c['saturated_fraction']:.0f} %"
            label = controller_label(name, LABELS)
            rows.append(f"| {i + 1} | {label} | {c['initial_mm']:.1f} | {fin} | {t20} | {u} | {sat} |")
    head = "| ref | controller | initial [mm] | final [mm] | first time at 20 % [s] | final ‖u‖ [rad/s] | saturated |"
    return head + "\n|---|---|---|---|---|---|---|\n" + "\n".join(rows)


def snapshot_table(rows: list[dict]) -> str:
    """Markdown: the step-response check per snapshot (:func:`snapshot_scan`)."""
    body = "\n".join(
        f"| {e['snapshot']} | {e['epoch']} | diverged | | | {e['median_potential_force']:.1e} |" if "diverged" in e else
        f"| {e['snapshot']} | {e['epoch']} | {e['median_cos']:.2f} | {100 * e['fraction_cos_above_0.5']:.0f} % | "
        f"{e['median_latent_cos']:.2f} | {e['median_potential_force']:.1e} |" for e in rows)
    return ("| snapshot | epoch | median cosine (keypoints) | cosines > 0.5 | median cosine (latent) | "
            "median potential force $\\lVert g \\rVert$ |\n|---|---|---|---|---|---|\n" + body)


def model_checks_text(checks: dict) -> str:
    """Markdown: one paragraph with the numbers of :func:`model_checks`."""
    a, p = checks["actuation"], checks["prediction"]
    last = p["horizons_s"][-1]
    return (
        f"Step responses ({a['n_scored']} commands that move the puppet): median cosine {a['median_cos']:.2f} on the "
        f"keypoints ({a['median_latent_cos']:.2f} in the latent space), {100 * a['fraction_cos_above_0.5']:.0f} % of "
        f"the cosines above 0.5, median length ratio {a['median_ratio']:.2f}; under u = 0 over the same "
        f"{a['seconds']:g} s the model drifts by {', '.join(f'{d:.1f}' for d in a['model_drift_mm'])} mm from its "
        f"start (the simulation: {', '.join(f'{d:.2f}' for d in a['true_drift_mm'])} mm). "
        f"Open-loop prediction after {last:g} s: error "
        f"{', '.join(f'{row[-1]:.0f}' for row in p['error_mm'])} mm against a motion of "
        f"{', '.join(f'{row[-1]:.0f}' for row in p['motion_mm'])} mm (per reference pulse; at the start the error "
        f"is the reconstruction of the initial pose, {p['initial_error_mm'][0]:.1f} mm).")


def data_summary_text(s: dict) -> str:
    """Markdown, two bullets with the numbers of :func:`data_summary`."""
    e = s["interpolation_error_mm"]
    return (f"- {s['n_runs']} runs of 10 s simulated in {s['simulation_seconds']} s; largest mean keypoint distance "
            f"from the start {s['max_mean_keypoint_distance_mm']:.0f} mm; PCA of the motion: {s['pca_components_99']} "
            f"components for 99 % of the variance.\n- The 4 Hz recording interpolated to the training rate against the "
            f"simulation: mean keypoint error {e['mean']:.2f} mm, 99th percentile {e['p99']:.1f} mm, max "
            f"{e['max']:.1f} mm.")


def model_summary_text(s: dict, snapshot: str, epoch: int, epochs: int) -> str:
    """Markdown, three bullets with the numbers of :func:`model_summary`."""
    f, r = s["final_loss"], s["reconstruction_mm"]
    forces = ", ".join(f"{k} {v:.2e}" for k, v in s["latent_term_scales"].items())
    return (f"- Model `{snapshot}.pt`: epoch {epoch} of {epochs}, {s['training_hours']:.2f} h of training on a 2-core "
            f"CPU; loss {f['total']:.4f} (AE {f['ae']:.4f}, LNN,d {f['lnn_latent']:.2e}, LNN,n {f['lnn_full']:.4f}).\n"
            f"- Median learned latent forces over the data: {forces} (input: per rad/s of command, the largest "
            f"singular value of $d\\varphi^\\intercal B_\\theta$).\n- Reconstruction of the simulated keypoints: mean "
            f"{r['mean']:.2f} mm, 95th percentile {r['p95']:.2f} mm (the motion itself: mean "
            f"{s['motion_mm_mean']:.1f} mm from the initial pose).")


# ----------------------------------------------------------------------------- choices stored with the model
def _choice_key(puppet: Puppet, model: ROLNN, settings: PuppetRegulationSettings, **extra: object) -> dict:
    """What a stored choice of this chapter depends on: the model's weights, the puppet (its MJCF and what it
    observes), the regulation settings and the code that simulates and controls it."""
    import dataclasses

    import rolnn.control.gains as gains_code
    import rolnn.control.latent as latent_code
    from rolnn.core.choices import code_fingerprint, model_fingerprint
    from rolnn.systems.puppet import scene as scene_code

    return {"model": model_fingerprint(model), "mjcf": hashlib.sha256(puppet.mjcf().encode()).hexdigest()[:16],
            "observe_bar": puppet.observe_bar, "settings": dataclasses.asdict(settings),
            "code": code_fingerprint(scene_code, latent_code, gains_code, reachable_references, latent_gains,
                                     run_puppet_regulation, regulation_summary, step_response_runs, actuation_check,
                                     actuation_summary, snapshot_row, choose_gain_scale),
            **extra}


def stored_gain_scale(puppet: Puppet, model: ROLNN, q_train: np.ndarray, settings: PuppetRegulationSettings,
                      grid: tuple[float, ...]) -> tuple[float, dict]:
    """:func:`choose_gain_scale`, run once per model, puppet, settings, grid, training data and code and stored with
    the model (``data/choices/puppet_gain_scale.json``, :func:`rolnn.core.choices.stored_choice`; ``make
    revalidate`` recomputes). An empty grid (the quick build) needs no sweep and is not stored."""
    from rolnn.core.choices import array_fingerprint, stored_choice

    if not grid:
        return choose_gain_scale(puppet, model, q_train, settings, grid)
    key = _choice_key(puppet, model, settings, grid=[float(k) for k in grid], data=array_fingerprint(q_train))
    return stored_choice("puppet_gain_scale", key,
                         lambda: choose_gain_scale(puppet, model, q_train, settings, grid),
                         encode=lambda v: {"k": v[0], "sweep": {repr(float(k)): s for k, s in v[1].items()}},
                         decode=lambda d: (float(d["k"]), {float(k): s for k, s in d["sweep"].items()}))


def stored_snapshot_scan(name: str, compute: Callable[[], list[dict]], puppet: Puppet, model: ROLNN,
                         settings: PuppetRegulationSettings, data: PuppetDataset, snapshots: list[Path]
                         ) -> list[dict]:
    """A snapshot scan (:func:`snapshot_scan`, or ``ablations.adopted_snapshot_scan``: ``compute``) stored with the
    model it ends at (``data/choices/<name>.json``), keyed also by the data and the sha256 of every snapshot file
    it reads (``snapshots``): a new snapshot or another model rescans."""
    from rolnn.core.checkpoints import sha256_file
    from rolnn.core.choices import array_fingerprint, stored_choice

    files = sorted(sha256_file(p)[:16] for p in snapshots)
    key = _choice_key(puppet, model, settings, snapshots=files, data=array_fingerprint(data.q_rec[:, ::4]))
    return stored_choice(name, key, compute)


def stored_run_scan(run: str, snapshot: str, epoch: int, model: ROLNN, step_runs: dict, data: PuppetDataset,
                    puppet: Puppet, settings: PuppetRegulationSettings) -> list[dict]:
    """:func:`snapshot_scan` of the committed ``run``, stored with its model (:func:`stored_snapshot_scan`)."""
    from rolnn.core.checkpoints import checkpoint_dir

    files = [checkpoint_dir() / run / f"{s}.pt" for s in available_snapshots(run) if snapshot_epoch(run, s) <= epoch]
    return stored_snapshot_scan(f"{run}_snapshot_scan",
                                lambda: snapshot_scan(run, snapshot, epoch, model, step_runs, data),
                                puppet, model, settings, data, files)
