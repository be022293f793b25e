"""The pendulum experiments of paper Sec. experiments:pendulum: regulation and task-space tracking.

Each run returns an :class:`ExperimentResult` with ``t`` (T,), ``errors[name]`` (n_trials, T) of
||q - q_d||, ``latent_errors[name]`` of ||rho(q) - rho(q_d)||, ``manifold_errors[name]`` of
||phi(rho(q)) - phi(rho(q_d))|| (the error on the learned submanifold), and the trajectories.
A controller whose closed loop diverges is recorded with NaN errors and listed in ``diverged``.
"""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from rolnn import control
from rolnn.control import (
    CONTROLLERS,
    Controller,
    Diverged,
    SineReference,
    TabulatedReference,
    design_latent_gains,
    pullback_gains,
)
from rolnn.core.latent import encode_reference
from rolnn.core.model import ROLNN, load_pretrained
from rolnn.core.training import DT
from rolnn.evaluation import error_statistics, feedforward_error, fmt_value, latent_coverage, lift_floor, verdict
from rolnn.paths import read_results
from rolnn.plotting import controller_label
from rolnn.systems.base import Trajectory
from rolnn.systems.pendulum.config import (
    CIRCLES,
    PAPER_SCALE,
    PENDULUM_RUNS,
    REG_LATENT_KD,
    REG_LATENT_KP,
    REG_PD_KD,
    REG_PD_KP,
    TRACK_LATENT_KD,
    TRACK_LATENT_KP,
    TRACK_PD_KD,
    TRACK_PD_KP,
    TRAIN_SET,
    CircleRanges,
    PendulumScale,
    SamplingRanges,
    pendulum_params,
)
from rolnn.systems.pendulum.data import generate_dataset
from rolnn.systems.pendulum.mechanics import AugmentedPendulum
from rolnn.systems.pendulum.tasks import circle, ik_posture, observed_from_aug, sine_block, task_space_to_joints

REGULATION_CONTROLLERS = ("rolnn", "linear_intrusive", "pd")


TRACKING_CONTROLLERS = ("rolnn", "hybrid", "linear_intrusive", "pd")


@dataclass(frozen=True)
class Gains:
    """Gains of one experiment (App. datasets-models-pendulum), all diagonals."""

    latent_kp: tuple[float, ...]
    latent_kd: tuple[float, ...]
    pd_kp: tuple[float, ...]
    pd_kd: tuple[float, ...]

    @property
    def intrusive_kp(self) -> tuple[float, ...]:
        return self.pd_kp[:3]

    @property
    def intrusive_kd(self) -> tuple[float, ...]:
        return self.pd_kd[:3]

    def for_space(self, space: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(Kp, Kd) for a controller whose gains live in ``space`` (its class's ``gain_space``): ``latent`` (d,),
        ``full`` (n,) or ``pendulum`` (the 3 pendulum angles of the linear-intrusive baseline)."""
        spaces = {"latent": (self.latent_kp, self.latent_kd), "full": (self.pd_kp, self.pd_kd),
                  "pendulum": (self.intrusive_kp, self.intrusive_kd)}
        if space not in spaces:
            raise ValueError(f"no gains of space {space!r} in an experiment's Gains; spaces: {', '.join(spaces)}")
        return spaces[space]


REGULATION_GAINS = Gains(REG_LATENT_KP, REG_LATENT_KD, REG_PD_KP, REG_PD_KD)


TRACKING_GAINS = Gains(TRACK_LATENT_KP, TRACK_LATENT_KD, TRACK_PD_KP, TRACK_PD_KD)


@dataclass
class ExperimentResult:
    t: np.ndarray
    errors: dict[str, np.ndarray]
    latent_errors: dict[str, np.ndarray]
    manifold_errors: dict[str, np.ndarray]
    trajectories: dict[str, list[Trajectory | None]]
    references: list[TabulatedReference]
    diverged: dict[str, list[int]] = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)


def make_controller(name: str, reference: TabulatedReference, gains: Gains, model: ROLNN,
                    system: AugmentedPendulum, backend: str = "fast") -> Controller:
    """The controller ``name`` of the registry (:data:`rolnn.control.CONTROLLERS`) with the chapter's gains of its
    space (``gains.for_space``) and, for a class that has one, the numerical ``backend``."""
    if name not in TRACKING_CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose from {', '.join(TRACKING_CONTROLLERS)}")
    cls = CONTROLLERS[name]
    kp, kd = gains.for_space(cls.gain_space)
    options = {"backend": backend} if "backend" in inspect.signature(cls.__init__).parameters else {}
    return control.make_controller(name, reference, kp, kd, model=model, system=system, **options)


def _latent_and_manifold(model: ROLNN, q: np.ndarray, q_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        zt = model.encode(torch.tensor(q, dtype=torch.float64))
        zdt = model.encode(torch.tensor(q_d, dtype=torch.float64))
        lat = torch.linalg.norm(zt - zdt, dim=-1)
        man = torch.linalg.norm(model.decode(zt) - model.decode(zdt), dim=-1)
    return lat.numpy(), man.numpy()


def _run(problems: list[tuple[np.ndarray, np.ndarray, TabulatedReference]], controllers: tuple[str, ...],
         gains: Gains, model: ROLNN, system: AugmentedPendulum, duration: float, progress: bool,
         settings: dict) -> ExperimentResult:
    unknown = [c for c in controllers if c not in TRACKING_CONTROLLERS]
    if unknown:
        raise ValueError(f"unknown controllers {unknown}; choose from {TRACKING_CONTROLLERS}")
    n_steps = int(round(duration / DT))
    t = np.arange(n_steps) * DT
    res = ExperimentResult(t=t, errors={}, latent_errors={}, manifold_errors={}, trajectories={},
                           references=[p[2] for p in problems], settings=settings)
    for name in controllers:
        errs, lats, mans, trajs, bad = [], [], [], [], []
        t0 = time.perf_counter()
        ctrls = [make_controller(name, ref, gains, model, system) for _, _, ref in problems]
        # all trials of one controller stepped together (their laws batched); a diverged loop is an outcome, a
        # malformed controller (ValueError) is a bug and propagates
        runs, _ = system.simulate_many(ctrls, duration, [(q0, qd0) for q0, qd0, _ in problems], progress=progress)
        for i, ((_, _, ref), traj) in enumerate(zip(problems, runs, strict=True)):
            if traj is None:
                bad.append(i)
                nan = np.full(n_steps, np.nan)
                errs.append(nan)
                lats.append(nan)
                mans.append(nan)
                trajs.append(None)
                continue
            q_d = ref.q[:n_steps]
            errs.append(np.linalg.norm(traj.q - q_d, axis=1))
            lat, man = _latent_and_manifold(model, traj.q, q_d)
            lats.append(lat)
            mans.append(man)
            trajs.append(traj)
        res.errors[name] = np.stack(errs)
        res.latent_errors[name] = np.stack(lats)
        res.manifold_errors[name] = np.stack(mans)
        res.trajectories[name] = trajs
        res.diverged[name] = bad
        res.seconds[name] = time.perf_counter() - t0
    return res


def regulation_problems(n_trials: int, seed: int, n_steps: int, system: AugmentedPendulum
                        ) -> list[tuple[np.ndarray, np.ndarray, TabulatedReference]]:
    """Sec. experiments:pendulum: q0 ~ U(-pi/2, pi/2), q_d ~ U(-pi, pi) on the pendulum, q0 ~ U(-0.01, 0.01),
    q_d ~ U(-0.015, 0.015) on the mesh (augmented coordinates), at rest."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_trials):
        a0 = np.concatenate([rng.uniform(-np.pi / 2, np.pi / 2, 3), rng.uniform(-0.01, 0.01, 12)])
        a_d = np.concatenate([rng.uniform(-np.pi, np.pi, 3), rng.uniform(-0.015, 0.015, 12)])
        q_d = np.broadcast_to(system.h(a_d), (n_steps, 15))
        zero = np.zeros((n_steps, 15))
        out.append((system.h(a0), np.zeros(15), TabulatedReference(DT, q_d, zero, zero)))
    return out


def pendulum_and_model(variant: str = "paper", model: ROLNN | None = None) -> tuple[AugmentedPendulum, object]:
    """The augmented pendulum of a named variant (PENDULUM_VARIANTS) and, unless given, the committed
    RO-LNN trained on it (its best available snapshot)."""
    system = AugmentedPendulum(pendulum_params(variant))
    if model is None:
        model = load_pretrained(PENDULUM_RUNS[variant], "best-available")
    return system, model


def run_regulation(n_trials: int = 10, seed: int = 0, duration: float | None = None,
                   controllers: tuple[str, ...] = REGULATION_CONTROLLERS, scale: PendulumScale = PAPER_SCALE,
                   model: ROLNN | None = None, gains: Gains = REGULATION_GAINS,
                   progress: bool = True, variant: str = "paper", system: AugmentedPendulum | None = None
                   ) -> ExperimentResult:
    """Regulation to random set points (paper Fig. bd_pend:regulation_errors_median_over_time) on the pendulum
    ``variant``, with the model trained on it unless ``model`` is given; ``system`` (with ``model``) replaces the
    named variant, e.g. a pendulum of the coupling sweep."""
    if n_trials < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}")
    duration = duration if duration is not None else scale.control_duration
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration >= 2 * DT):
        raise ValueError(f"duration must be a finite number of seconds >= {2 * DT}, got {duration}")
    if system is None:
        system, model = pendulum_and_model(variant, model)
    elif model is None:
        raise ValueError("run_regulation(system=...) needs the model trained on that system")
    problems = regulation_problems(n_trials, seed, int(round(duration / DT)), system)
    settings = {"n_trials": n_trials, "seed": seed, "duration": duration, "quick": scale.quick, "gains": gains.__dict__,
                "variant": system.variant}
    return _run(problems, controllers, gains, model, system, duration, progress, settings)


def _designed_gains(model: ROLNN, q_train: np.ndarray, n_samples: int, paper: Gains) -> Gains:
    """App. gains: latent Kd the diagonal of the median pullback of ``paper``'s full-order Kd over ``n_samples``
    evenly spaced training states q_train (..., n), Kp / Kd the ratio of ``paper``'s latent gains; the full-order
    PD gains stay ``paper``'s."""
    q = np.asarray(q_train).reshape(-1, np.asarray(q_train).shape[-1])
    sample = q[:: max(1, q.shape[0] // n_samples)]
    ratio = paper.latent_kp[0] / paper.latent_kd[0]
    kp, kd = design_latent_gains(model, sample, np.diag(paper.pd_kd), ratio)
    return Gains(tuple(float(x) for x in kp), tuple(float(x) for x in kd), paper.pd_kp, paper.pd_kd)


def designed_regulation_gains(model: ROLNN, q_train: np.ndarray, n_samples: int = 2000) -> Gains:
    """App. gains for regulation (:func:`_designed_gains` of the paper's regulation gains)."""
    return _designed_gains(model, q_train, n_samples, REGULATION_GAINS)


def designed_tracking_gains(model: ROLNN, q_train: np.ndarray, n_samples: int = 2000) -> Gains:
    """App. gains for tracking (:func:`_designed_gains` of the paper's tracking gains; Kp / Kd = 10)."""
    return _designed_gains(model, q_train, n_samples, TRACKING_GAINS)


def control_headline(model: ROLNN, variant: str, q_train: np.ndarray, n_trials: int = 10, seed: int = 0,
                     scale: PendulumScale = PAPER_SCALE) -> dict:
    """The headline control numbers of chapters 03 and 04 for one model of the pendulum ``variant`` (issue 15:
    their spread over training seeds): RO-LNN / PD median final regulation error and median time-averaged
    tracking error, each with the paper's and the designed latent gains, on the chapters' test problems
    (``seed``); a ratio is inf where the RO-LNN median run diverged; for tracking also the lifted feedforward
    error of the model on the circles (:func:`rolnn.evaluation.feedforward_error`, medians over the circles).
    Where no test problem can be drawn for the model (e.g. no circle inside its latent box: a RuntimeError of the
    sampler), that task holds ``"error"`` instead of numbers. ``q_train``: the training states (gain design)."""
    out: dict = {"variant": variant, "n_trials": n_trials, "seed": seed, "quick": scale.quick}
    runs = {
        "regulation": (run_regulation, REGULATION_GAINS, designed_regulation_gains(model, q_train), "final"),
        "tracking": (run_tracking, TRACKING_GAINS, designed_tracking_gains(model, q_train), "time_average"),
    }
    for task, (run, paper_gains, designed, measure) in runs.items():
        try:
            res = run(n_trials, seed, scale=scale, controllers=("rolnn", "pd"), model=model, gains=paper_gains,
                      progress=False, variant=variant)
        except RuntimeError as exc:  # no test problem fits the model (e.g. no circle inside its latent box)
            out[task] = {"measure": measure, "error": f"{type(exc).__name__}: {exc}"}
            continue
        res_d = run(n_trials, seed, scale=scale, controllers=("rolnn",), model=model, gains=designed,
                    progress=False, variant=variant)
        med = {name: error_statistics(e, res.t)[measure]["median"] for name, e in res.errors.items()}
        med["rolnn_designed"] = error_statistics(res_d.errors["rolnn"], res.t)[measure]["median"]
        out[task] = {"measure": measure, "median": med,
                     "ratio_to_pd": {"paper_gains": med["rolnn"] / med["pd"],
                                     "designed_gains": med["rolnn_designed"] / med["pd"]},
                     "n_diverged": {"rolnn": len(res.diverged["rolnn"]), "pd": len(res.diverged["pd"]),
                                    "rolnn_designed": len(res_d.diverged["rolnn"])},
                     "designed_gains": {"Kp": designed.latent_kp, "Kd": designed.latent_kd}}
        if task == "tracking":
            out[task]["reference_sampling"] = res.extra["reference_sampling"]
            # check (c) of rolnn.evaluation: the lifted feedforward on these circles against the exact one
            system = pendulum_and_model(variant, model)[0]
            ff = [feedforward_error(model, system, ref, res.t[::50]) for ref in res.references]
            out[task]["feedforward_error"] = {k: float(np.median([f[k] for f in ff])) for k in
                                              ("median_relative", "nominal_median_relative", "floor_median_relative")}
    return out


def regulation_consequence(model: ROLNN, system: AugmentedPendulum, q_train: np.ndarray, n_trials: int = 10,
                           seed: int = 0, duration: float = 5.0) -> dict:
    """What a projection means for control (DESIGN section 9): RO-LNN (designed gains) and PD regulation on
    ``n_trials`` set points, their median final errors and ratio, and the lift floor of the holding force at the
    set points (the part of g(q_d) outside the range of d rho^T; median over set points)."""
    gains = designed_regulation_gains(model, q_train)
    res = run_regulation(n_trials, seed, duration, controllers=("rolnn", "pd"), model=model, gains=gains,
                         progress=False, system=system)
    stats = {name: error_statistics(e, res.t) for name, e in res.errors.items()}
    floor = [feedforward_error(model, system, ref, np.array([0.0]))["floor_median_relative"]
             for ref in res.references]
    final = {name: st["final"]["median"] for name, st in stats.items()}
    return {"final_error_median": final, "ratio_to_pd": final["rolnn"] / final["pd"],
            "n_diverged": {name: st["n_diverged"] for name, st in stats.items()},
            "lift_floor_median": float(np.median(floor)),
            "designed_gains": {"Kp": gains.latent_kp, "Kd": gains.latent_kd},
            "n_trials": n_trials, "seed": seed, "duration": duration}


def sample_circle(rng: np.random.Generator, reach: float, ranges: CircleRanges = CIRCLES
                  ) -> tuple[np.ndarray, float, float]:
    """A circle in the paper's ranges (``CIRCLES``: centre x in [0.5, 1] m, z in [-1, 1] m, radius
    [0.25, 0.8] m, 0.5-3 Hz), redrawn until it lies inside the workspace (|centre| + r <= margin * reach and
    |centre| - r >= 0.2 m; the paper's ranges reach beyond our arm). Returns centre (2,), radius, frequency."""
    for _ in range(10_000):
        centre = np.array([rng.uniform(*ranges.centre_x), rng.uniform(*ranges.centre_z)])
        radius = rng.uniform(*ranges.radius)
        freq = rng.uniform(*ranges.frequency)
        if np.linalg.norm(centre) + radius <= ranges.reach_margin * reach and np.linalg.norm(centre) - radius >= 0.2:
            return centre, radius, freq
    raise RuntimeError("could not sample a reachable circle")


@dataclass(frozen=True)
class JointBox:
    """Per-joint range of the pendulum's positions [rad] and speeds [rad/s] (augmented coordinates) in a data
    set: where a learned model has seen the pendulum. Arrays (3,)."""

    q_lo: np.ndarray
    q_hi: np.ndarray
    qd_lo: np.ndarray
    qd_hi: np.ndarray

    @classmethod
    def of(cls, q_pend: np.ndarray, qd_pend: np.ndarray) -> JointBox:
        """The box of samples q_pend, qd_pend (..., 3)."""
        q, qd = np.asarray(q_pend).reshape(-1, 3), np.asarray(qd_pend).reshape(-1, 3)
        return cls(q.min(0), q.max(0), qd.min(0), qd.max(0))

    def inside(self, q_pend: np.ndarray, qd_pend: np.ndarray) -> np.ndarray:
        """Per sample, whether every joint position and speed lies in the box: (T, 3) x 2 -> (T,) bool."""
        return np.all((q_pend >= self.q_lo) & (q_pend <= self.q_hi) & (qd_pend >= self.qd_lo) & (qd_pend <= self.qd_hi),
                      axis=-1)


def training_joint_box(variant: str = "paper") -> JointBox:
    """The JointBox of the paper-scale training set of the pendulum ``variant`` (the data of its committed
    model; generated once and cached, about 17 s)."""
    ds = generate_dataset(TRAIN_SET, pendulum_params(variant), progress=False)
    return JointBox.of(ds.q_aug[..., :3], ds.qd_aug[..., :3])


@dataclass(frozen=True)
class LatentBox:
    """The per-axis [0.5, 99.5] percentile box of a model's training latents z = rho(q) and the 99.5th
    percentile of their speeds |d rho qd| (rolnn.evaluation.latent_coverage): where the learned terms were fitted."""

    model: ROLNN
    q_train: np.ndarray
    qd_train: np.ndarray

    @classmethod
    def of(cls, model: ROLNN, variant: str = "paper", n_per_run: int = 500) -> LatentBox:
        """The box of ``model`` over the paper-scale training set of ``variant`` (``n_per_run`` samples per run)."""
        ds = generate_dataset(TRAIN_SET, pendulum_params(variant), progress=False)
        step = max(1, ds.q.shape[1] // n_per_run)
        return cls(model, ds.q[:, ::step].reshape(-1, ds.q.shape[-1]), ds.qd[:, ::step].reshape(-1, ds.q.shape[-1]))

    def fraction_outside(self, q: np.ndarray, qd: np.ndarray, every: int = 10) -> float:
        """The fraction of the states q, qd (T, n) (every ``every``-th) outside the latent box or faster than it."""
        cov = latent_coverage(self.model, self.q_train, self.qd_train, q[::every], qd[::every])
        return 1.0 if cov["max_speed_over_train"] > 1.0 else cov["fraction_outside"]


def draw_tracking_circle(rng: np.random.Generator, system: AugmentedPendulum, t: np.ndarray, box: JointBox,
                         ranges: CircleRanges = CIRCLES) -> dict:
    """A tracking circle of the paper's ranges whose joint-space reference stays inside the training data:
    circles (sample_circle) are mapped to joint space (IK from the posture nearest the hanging one, with the
    null-space posture term of ``ranges``) and redrawn while any reference state leaves ``box``.
    Returns centre, radius, frequency, the task path x (T, 2), the joint reference p, pd, pdd (T, 3) each and
    ``rejected``, the number of circles redrawn before this one."""
    reach = float(np.sum(system.link_lengths))
    for rejected in range(ranges.max_draws):
        centre, radius, freq = sample_circle(rng, reach, ranges)
        x, xd, xdd = circle(t, centre, radius, freq)
        p, pd, pdd = task_space_to_joints(system, x, xd, xdd, q_init=ik_posture(system, x[0]),
                                          posture_gain=ranges.posture_gain)
        if bool(np.all(np.isfinite(p)) and box.inside(p, pd).all()):
            return {"centre": centre.tolist(), "radius": radius, "frequency": freq, "task_path": x,
                    "joints": (p, pd, pdd), "rejected": rejected}
    raise RuntimeError(f"no circle of {ranges} stayed inside the training data in {ranges.max_draws} draws: widen "
                       "the data (rolnn.systems.pendulum.config.TRAIN_SET) or raise CircleRanges.max_draws")


def tracking_problems(n_trials: int, seed: int, n_steps: int, system: AugmentedPendulum, box: JointBox | None = None,
                      ranges: CircleRanges = CIRCLES, latent_box: LatentBox | None = None
                      ) -> tuple[list[tuple[np.ndarray, np.ndarray, TabulatedReference]], list[dict]]:
    """Task-space circles for the pendulum tip (draw_tracking_circle: inside ``box``, by default the training
    data of the system's variant) and random sines on the mesh, in augmented coordinates, mapped to observed
    ones; each run starts on its reference. With ``latent_box`` a reference is also drawn again while more than
    ``ranges.max_latent_outside`` of its states leave the tracked model's latent box. The circle records keep
    their counts: ``rejected`` (joint range) and ``rejected_latent`` (latent box)."""
    rng = np.random.default_rng(seed)
    r = SamplingRanges()
    t = np.arange(n_steps) * DT
    box = box if box is not None else training_joint_box(system.variant)
    out, circles = [], []
    for _ in range(n_trials):
        rejected, rejected_latent = 0, 0
        while True:
            c = draw_tracking_circle(rng, system, t, box, ranges)
            rejected += c["rejected"]
            p, pd, pdd = c.pop("joints")
            amp = rng.uniform(*r.sine_amp_ms, 12)
            f = rng.uniform(*r.sine_freq_ms, 12)
            q0_ms = rng.uniform(-r.q_ms0, r.q_ms0, 12)
            phase = SineReference.through(q0_ms, amp, f).phase
            m, md, mdd = sine_block(t, amp, f, phase)
            a, ad, add = np.hstack([p, m]), np.hstack([pd, md]), np.hstack([pdd, mdd])
            q, qd, qdd = observed_from_aug(system, a, ad, add)
            outside = latent_box.fraction_outside(q, qd) if latent_box is not None else 0.0
            if outside <= ranges.max_latent_outside:
                break
            rejected_latent += 1
            if rejected + rejected_latent >= ranges.max_draws:
                raise RuntimeError(f"no circle stayed inside the model's latent box in {ranges.max_draws} draws "
                                   "(raise CircleRanges.max_draws or max_latent_outside)")
        ref = TabulatedReference(DT, q, qd, qdd)
        out.append((q[0].copy(), qd[0].copy(), ref))
        circles.append({**c, "rejected": rejected, "rejected_latent": rejected_latent, "latent_outside": outside})
    return out, circles


def reference_sampling_summary(circles: list[dict]) -> dict[str, float | int]:
    """How many circles were drawn to get the accepted ones: accepted, rejected for the joint range, for the
    latent box, and the rejection rate."""
    joint = int(sum(c["rejected"] for c in circles))
    latent = int(sum(c.get("rejected_latent", 0) for c in circles))
    drawn = joint + latent + len(circles)
    return {"accepted": len(circles), "rejected": joint + latent, "rejected_joint_range": joint,
            "rejected_latent_box": latent, "rejection_rate": (joint + latent) / drawn if circles else float("nan")}


_TRACKING_PROBLEMS: dict[tuple, tuple[object, tuple[list, list[dict]]]] = {}
"""The last tracking problems drawn (keyed by their arguments and the model's identity; the model is kept with
them so that its id cannot be reused by another object while the entry lives)."""


def run_tracking(n_trials: int = 10, seed: int = 0, duration: float | None = None,
                 controllers: tuple[str, ...] = TRACKING_CONTROLLERS, projected: bool = False,
                 scale: PendulumScale = PAPER_SCALE,
                 model: ROLNN | None = None, gains: Gains = TRACKING_GAINS, progress: bool = True,
                 variant: str = "paper") -> ExperimentResult:
    """Tracking of task-space circles (paper Figs. bd_pend:tracking_errors_median_over_time and following) on the
    pendulum ``variant``, with the model trained on it unless ``model`` is given.

    ``projected=True`` tracks the reference projected onto the learned submanifold, phi(rho(q_d))."""
    if n_trials < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}")
    duration = duration if duration is not None else scale.control_duration
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration >= 2 * DT):
        raise ValueError(f"duration must be a finite number of seconds >= {2 * DT}, got {duration}")
    system, model = pendulum_and_model(variant, model)
    n_steps = int(round(duration / DT))
    key = (n_trials, seed, n_steps, system.variant, id(model), CIRCLES)
    if key not in _TRACKING_PROBLEMS:  # drawing them takes ~10 s per circle at paper scale; the chapter asks 3 times
        latent_box = LatentBox.of(model, system.variant) if CIRCLES.max_latent_outside < 1.0 else None
        _TRACKING_PROBLEMS.clear()
        _TRACKING_PROBLEMS[key] = (model, tracking_problems(n_trials, seed, n_steps, system, latent_box=latent_box))
    problems, circles = _TRACKING_PROBLEMS[key][1]
    circles = [dict(c) for c in circles]
    if projected:
        problems = [(q0, qd0, project_reference(model, ref)) for q0, qd0, ref in problems]
    settings = {"n_trials": n_trials, "seed": seed, "duration": duration, "quick": scale.quick, "projected": projected,
                "gains": gains.__dict__, "variant": system.variant, "circles": CIRCLES.__dict__}
    res = _run(problems, controllers, gains, model, system, duration, progress, settings)
    res.extra["circles"] = circles
    res.extra["reference_sampling"] = reference_sampling_summary(circles)
    return res


def project_reference(model: ROLNN, ref: TabulatedReference) -> TabulatedReference:
    """The reference projected onto the learned submanifold:
    (phi(rho(q_d)), d phi zd_d, d phi zdd_d + d2phi[zd_d, zd_d])."""
    z, zd, zdd = encode_reference(model, ref.q, ref.qd, ref.qdd)
    with torch.no_grad():
        zt, zdt, zddt = (torch.as_tensor(x, dtype=torch.float64) for x in (z, zd, zdd))
        q, dphi, qd, d2 = model.ae.decode_jet(zt, zdt)
        qdd = (dphi @ zddt[..., None])[..., 0] + d2
    return TabulatedReference(ref.dt, q.numpy(), qd.numpy(), qdd.numpy())


def consecutive_regulation(model: ROLNN, controllers: tuple[str, ...] = REGULATION_CONTROLLERS, n_refs: int = 3,
                           segment: float = 3.0, seed: int = 1, gains: Gains = REGULATION_GAINS,
                           variant: str = "paper") -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Paper Fig. bd_pend:regulation_pend_dofs: one run through ``n_refs`` consecutive set points held for
    ``segment`` s each. Returns t (T,), the pendulum reference (T, 3) and each controller's pendulum DoFs
    (augmented, rad) up to its end (shorter if it diverged)."""
    system = AugmentedPendulum(pendulum_params(variant))
    rng = np.random.default_rng(seed)
    n_seg = int(round(segment / DT))
    a_refs = [np.concatenate([rng.uniform(-np.pi / 2, np.pi / 2, 3), rng.uniform(-0.015, 0.015, 12)])
              for _ in range(n_refs)]
    a_d = np.concatenate([np.broadcast_to(a, (n_seg, 15)) for a in a_refs])
    zero = np.zeros_like(a_d)
    ref = TabulatedReference(DT, system.h(a_d), zero, zero)
    runs = {}
    for name in controllers:
        ctrl = make_controller(name, ref, gains, model, system)
        try:
            traj = system.simulate(ctrl, duration=n_refs * segment, initial=(system.h(np.zeros(15)), np.zeros(15)))
            runs[name] = traj.q_aug[:, :3]
        except Diverged:
            runs[name] = np.empty((0, 3))
    return np.arange(a_d.shape[0]) * DT, a_d[:, :3], runs


def stress_test_claims(chapter: str) -> str:
    """A markdown table of a chapter's claims measured on the ``coupled`` stress-test variant, from its committed
    paper-scale results (``results/coupled/<chapter>.json``, written by ``make coupled``). Refused where the
    committed coupled model is not the one they were computed from: by the sha256 of every model the run loaded
    (``rolnn.paths.check_provenance``) where the file records them, else by the best snapshot and its epoch."""
    from rolnn.core.checkpoints import best_snapshot
    from rolnn.paths import check_provenance

    r = read_results(chapter, variant="coupled")
    if r.get("variant") != "coupled" or r.get("quick"):
        raise ValueError(f"results/coupled/{chapter}.json is not a paper-scale run of the coupled variant: "
                         "rerun `make coupled`")
    if "provenance" in r and (problems := check_provenance(r, f"results/coupled/{chapter}.json")):
        raise ValueError("; ".join(problems) + " (`make coupled`)")
    snap, epoch = best_snapshot(PENDULUM_RUNS["coupled"])
    if (r.get("model"), r.get("model_epoch")) != (snap, epoch):
        raise ValueError(f"results/coupled/{chapter}.json quotes the coupled model {r.get('model')}.pt (epoch "
                         f"{r.get('model_epoch')}), but the committed one is {snap}.pt (epoch {epoch}): rerun "
                         "`make coupled` before the book quotes it")
    rows = "\n".join(f"| {c['claim']} | {verdict(c['reproduced'])} | {c['numbers']} |" for c in r["claims"])
    return (f"Coupled variant, model `{r['model']}.pt` (epoch {r['model_epoch']}), {r['n_trials']} trials "
            f"(`results/coupled/{chapter}.json`):\n\n| claim | status | numbers |\n|---|---|---|\n{rows}")


# ----------------------------------------------------------------------------- the chapters' analyses (03, 04)
PAPER_EPOCHS = 2000
"""The paper's training budget: a chapter's claims carry a note when its model has trained fewer epochs."""


def with_designed(res: ExperimentResult, res_d: ExperimentResult) -> tuple[dict[str, np.ndarray], dict[str, list[int]]]:
    """The errors of ``res`` plus those of the RO-LNN run with the designed gains (``res_d``) as ``rolnn_designed``,
    and the diverged runs of each controller (their indices)."""
    errors = {**res.errors, "rolnn_designed": res_d.errors["rolnn"]}
    return errors, {**res.diverged, "rolnn_designed": res_d.diverged["rolnn"]}


def setpoint_split(errors: dict[str, np.ndarray], references: list[TabulatedReference], system: AugmentedPendulum,
                   q_train: np.ndarray) -> dict:
    """Which regulation set points lie inside the training data's per-joint range of pendulum angles (every joint's
    angle between the smallest and the largest the training runs reach; angles through the inverse observation map)
    and the median final error of each controller over the set points inside and outside (the paper's protocol
    draws q_d ~ U(-pi, pi) while its data start in [-pi/2, pi/2]: most set points lie outside). errors (trials, T)
    per controller, as the chapter's (a diverged run counts as infinite)."""
    angles = system.h_inv(np.asarray(q_train).reshape(-1, system.n))[:, :3]
    lo, hi = angles.min(axis=0), angles.max(axis=0)
    target = np.array([system.h_inv(ref.q[0])[:3] for ref in references])
    inside = np.all((target >= lo) & (target <= hi), axis=1)
    out: dict = {"joint_range_rad": {"low": lo.tolist(), "high": hi.tolist()}, "inside": inside.tolist(),
                 "n_inside": int(inside.sum()), "n_outside": int((~inside).sum()), "median_final": {}}
    for group, mask in (("inside", inside), ("outside", ~inside)):
        out["median_final"][group] = {name: (float(np.median(e[mask, -1])) if mask.any() else None)
                                      for name, e in errors.items()}
    return out


def setpoint_split_table(split: dict, fmt: object) -> str:
    """Markdown: :func:`setpoint_split`; ``fmt(name, x)`` formats a controller's median (value_formatter)."""
    names = list(split["median_final"]["inside"])
    head = "| set points | count | " + " | ".join(controller_label(n) for n in names) + " |\n"
    head += "|---|---|" + "---|" * len(names) + "\n"
    rows = []
    for group in ("inside", "outside"):
        med = split["median_final"][group]
        rows.append(f"| {group} the training range | {split[f'n_{group}']} | "
                    + " | ".join("none" if med[n] is None else fmt(n, med[n]) for n in names) + " |")
    return head + "\n".join(rows)


def value_formatter(diverged: dict[str, list[int]], n_trials: int):  # noqa: ANN201 - returns fmt(name, x, unit="")
    """``fmt(name, x, unit="")``: a controller's median for a reader, "diverged (k of n)" instead of inf."""

    def fmt(name: str, x: float, unit: str = "") -> str:
        return fmt_value(x, len(diverged.get(name, ())), n_trials, unit)

    return fmt


def gains_table(paper: tuple[tuple[float, ...], tuple[float, ...]], designed: Gains, digits: int = 2) -> str:
    """Markdown: the paper's and the designed latent Kp, Kd."""
    kp, kd = designed.latent_kp, designed.latent_kd
    return ("| gains | latent Kp | latent Kd |\n|---|---|---|\n"
            f"| paper | {paper[0]} | {paper[1]} |\n"
            f"| designed (App. gains) | {tuple(round(x, digits) for x in kp)} | "
            f"{tuple(round(x, digits) for x in kd)} |")


def pullback_gain_diagonals(model: ROLNN, q_train: np.ndarray, kd_full: tuple[float, ...], n_samples: int = 2000
                            ) -> tuple[np.ndarray, np.ndarray]:
    """App. gains: the diagonals (S, d) of the pullback of the full-order Kd over ~``n_samples`` evenly spaced
    training states, and each latent axis's spread (95th / 5th percentile) (d,)."""
    q = np.asarray(q_train).reshape(-1, np.asarray(q_train).shape[-1])
    sample = q[:: max(1, q.shape[0] // n_samples)]
    diag = np.diagonal(pullback_gains(model, sample, np.diag(kd_full)), axis1=1, axis2=2)
    return diag, np.percentile(diag, 95, axis=0) / np.percentile(diag, 5, axis=0)


def holding_force(model: ROLNN, system: AugmentedPendulum, references: list[TabulatedReference]) -> tuple[dict, str]:
    """Chapter 03's diagnosis: the relative error of the lifted holding force d rho^T g at each set point, for the
    learned model, for the true system pulled back through the learned embedding (nominal) and the floor of any
    lift d rho^T tau, and that floor for the ideal chart (the pendulum angles of h^-1: d rho = (dh^-1)[:3]).
    Returns the summary (medians and the learned model's range) and a Markdown table for the chapter."""
    hold = [feedforward_error(model, system, ref, np.array([0.0])) for ref in references]
    rel, rel_nom, rel_floor = (np.array([h[k] for h in hold]) for k in
                               ("median_relative", "nominal_median_relative", "floor_median_relative"))
    ideal = []
    for ref in references:
        q_d = ref(0.0)[0]
        ideal.append(lift_floor(np.linalg.inv(system.dh(system.h_inv(q_d)))[:3],
                                system.dynamics_terms(q_d, np.zeros(system.n))[2]))
    ideal = np.array(ideal)
    summary = {"median": float(np.median(rel)), "min": float(rel.min()), "max": float(rel.max()),
               "nominal_median": float(np.median(rel_nom)), "floor_median": float(np.median(rel_floor)),
               "ideal_chart_floor_median": float(np.median(ideal))}

    def row(label: str, x: np.ndarray) -> str:
        return f"| {label} | {100 * np.median(x):.0f} % | {100 * x.min():.0f}-{100 * x.max():.0f} % |\n"

    text = (f"Relative error of the lifted holding force at the {len(hold)} set points (median $\\lVert g \\rVert$ "
            f"{np.median([h['median_exact_norm'] for h in hold]):.1f}):\n\n"
            "| lift | median | range |\n|---|---|---|\n"
            + row("learned latent model", rel)
            + row("true system pulled back through the learned embedding (a perfect latent model)", rel_nom)
            + row("best possible lift $d\\rho^\\intercal\\tau$ (the part of $g$ outside its range)", rel_floor)
            + row("best lift of the ideal chart (the mesh forces any 3-D chart drops)", ideal)
            + "\nThe best possible lift is $\\min_\\tau \\lVert d\\rho^\\intercal\\tau - g\\rVert / \\lVert g\\rVert$: "
            "no latent model can lift the rest.")
    return summary, text


def tracking_example(model: ROLNN, system: AugmentedPendulum, res: ExperimentResult, i: int = 0) -> dict:
    """The arguments of :func:`rolnn.systems.pendulum.plots.plot_task_space_tracking` for the ``i``-th circle of a
    tracking run: the task-space reference and its projection on the learned submanifold, the controllers' tip
    paths, and the first mesh coordinate of the reference, its projection and the runs (augmented)."""
    ref = res.references[i]
    a_ref, a_proj = system.h_inv(ref.q), system.h_inv(project_reference(model, ref).q)
    runs = res.trajectories
    paths = {name: system.end_effector(runs[name][i].q_aug[:, :3])
             for name in ("rolnn", "hybrid", "pd") if runs[name][i] is not None}
    mesh = {"reference": a_ref[:, 3], "projected reference": a_proj[:, 3]}
    if runs["rolnn"][i] is not None:
        mesh["rolnn"] = runs["rolnn"][i].q_aug[:, 3]
        with torch.no_grad():
            on_man = model.decode(model.encode(torch.tensor(runs["rolnn"][i].q))).numpy()
        mesh["RO-LNN on the submanifold"] = system.h_inv(on_man)[:, 3]
    if runs["linear_intrusive"][i] is not None:
        mesh["linear_intrusive"] = runs["linear_intrusive"][i].q_aug[:, 3]
    return {"reference": system.end_effector(a_ref[:, :3]), "projected": system.end_effector(a_proj[:, :3]),
            "paths": paths, "t": res.t, "mesh": mesh}


def tracking_animation(system: AugmentedPendulum, res: ExperimentResult, i: int = 0,
                       controllers: tuple[str, ...] = ("rolnn", "pd")) -> dict:
    """The arguments of :func:`rolnn.systems.pendulum.plots.animate_pendulum` for the ``i``-th circle of a tracking
    run: the time grid, each controller's pendulum angles (augmented; empty where it diverged), the reference's
    posture and its tip path."""
    a_ref = system.h_inv(res.references[i].q)[:, :3]
    runs = {name: (res.trajectories[name][i].q_aug[:, :3] if res.trajectories[name][i] is not None
                   else np.empty((0, 3))) for name in controllers}
    return {"t": res.t, "runs": runs, "reference": a_ref, "tip_reference": system.end_effector(a_ref)}


def tracking_coverage(model: ROLNN, system: AugmentedPendulum, res: ExperimentResult, res_d: ExperimentResult,
                      variant: str) -> list[dict]:
    """Chapter 04's diagnosis, per circle: the reference against the training data's latent box
    (:func:`rolnn.evaluation.latent_coverage`, every 10th state), the lifted feedforward error (every 50th), and
    which controllers diverged on it."""
    box = LatentBox.of(model, variant)  # the paper-scale training data, as the reference sampler uses
    out = []
    for i, (ref, c) in enumerate(zip(res.references, res.extra["circles"], strict=True)):
        n = res.t.size
        cov = latent_coverage(model, box.q_train, box.qd_train, ref.q[:n:10], ref.qd[:n:10])
        ff = feedforward_error(model, system, ref, res.t[::50])
        out.append({**cov, "feedforward_error": ff, "frequency": c["frequency"], "radius": c["radius"],
                    "diverged": {"rolnn": i in res.diverged["rolnn"], "rolnn_designed": i in res_d.diverged["rolnn"],
                                 "hybrid": i in res.diverged["hybrid"]}})
    return out


def coverage_table(coverage: list[dict]) -> str:
    """Markdown: :func:`tracking_coverage` per circle."""
    def ok(c: dict, name: str) -> str:
        return "diverged" if c["diverged"][name] else "ok"

    rows = "\n".join(
        f"| {i + 1} | {c['frequency']:.2f} | {c['radius']:.2f} | {100 * c['fraction_outside']:.0f} % | "
        f"{c['max_speed_over_train']:.1f} | {100 * c['feedforward_error']['median_relative']:.0f} % | "
        f"{100 * c['feedforward_error']['nominal_median_relative']:.0f} % | "
        f"{100 * c['feedforward_error']['floor_median_relative']:.0f} % | {ok(c, 'rolnn')} | "
        f"{ok(c, 'rolnn_designed')} | {ok(c, 'hybrid')} |" for i, c in enumerate(coverage))
    return ("| circle | f [Hz] | r [m] | outside the training box | max latent speed / training p99.5 | feedforward "
            "error | nominal | floor | RO-LNN (paper gains) | RO-LNN (designed) | hybrid |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n" + rows)


def sampling_text(sampling: dict, max_latent_outside: float) -> str:
    """One sentence: how many circles were drawn and why some were drawn again."""
    return (f"Circles drawn: {sampling['accepted'] + sampling['rejected']}; drawn again: "
            f"{sampling['rejected_joint_range']} whose joint reference left the training data's range, "
            f"{sampling['rejected_latent_box']} with more than {100 * max_latent_outside:.0f} % of their states "
            f"outside the model's latent box (rejection rate {100 * sampling['rejection_rate']:.0f} %).")


def diverged_text(diverged: dict[str, list[int]], n_trials: int, item: str = "run") -> str:
    """One sentence: the diverged runs of each controller (0-based indices in ``diverged``), numbered from 1 as the
    chapters' tables number their set points and circles (``item``: "set point", "circle")."""
    from rolnn.plotting import controller_label

    def one(name: str, v: list[int]) -> str:
        where = f" ({item}s {', '.join(str(i + 1) for i in v)})" if len(v) > 1 else f" ({item} {v[0] + 1})" if v else ""
        return f"{controller_label(name)} {len(v)}{where}"

    return f"Diverged runs (of {n_trials}): " + ", ".join(one(k, v) for k, v in diverged.items()) + "."


def control_claims(model: ROLNN, variant: str, q_train: np.ndarray, n_trials: int = 10, seed: int = 0,
                   scale: PendulumScale = PAPER_SCALE) -> dict:
    """The control claims of chapters 03 and 04 for one model (issue 30: each claim per training seed), computed as
    those chapters compute them, on their test problems (``seed``) with their controllers, the paper's and the
    designed gains (App. gains from ``q_train``): regulation (``regulation_claims``: RO-LNN below PD with either
    gains, linear-intrusive below PD and fastest) and tracking (``tracking_claims``: RO-LNN below PD, the hybrid
    lowest, original vs projected reference). Returns the claims (``Claim.to_dict``) and the medians."""
    from rolnn.evaluation import settling_time
    from rolnn.evaluation.claims import regulation_claims, tracking_claims

    run = dict(n_trials=n_trials, seed=seed, scale=scale, model=model, variant=variant, progress=False)
    reg = run_regulation(**run)
    reg_d = run_regulation(**run, controllers=("rolnn",), gains=designed_regulation_gains(model, q_train))
    errors, diverged = with_designed(reg, reg_d)
    med = {k: error_statistics(e, reg.t)["final"]["median"] for k, e in errors.items()}
    settle = {k: float(np.median(settling_time(e, reg.t))) for k, e in errors.items()}
    claims = regulation_claims(med, settle, value_formatter(diverged, n_trials))
    trk = run_tracking(**run)
    trk_p = run_tracking(**run, projected=True, controllers=("rolnn",))
    trk_d = run_tracking(**run, controllers=("rolnn",), gains=designed_tracking_gains(model, q_train))
    t_errors, t_diverged = with_designed(trk, trk_d)
    avg = {k: error_statistics(e, trk.t)["time_average"]["median"] for k, e in t_errors.items()}
    projected = error_statistics(trk_p.errors["rolnn"], trk.t)["time_average"]["median"]
    claims += tracking_claims(avg, projected, len(trk_p.diverged["rolnn"]), n_trials,
                              value_formatter(t_diverged, n_trials))
    return {"n_trials": n_trials, "seed": seed, "quick": scale.quick, "claims": [c.to_dict() for c in claims],
            "regulation_final_median": med, "tracking_time_average_median": avg,
            "tracking_projected_median": projected,
            "diverged": {"regulation": diverged, "tracking": t_diverged}}
