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
from rolnn.control import CONTROLLERS, Controller, Diverged, TabulatedReference
from rolnn.core.model import ROLNN
from rolnn.core.training import DT
from rolnn.evaluation import error_statistics, feedforward_error, latent_coverage, settling_time
from rolnn.evaluation.claims import regulation_claims, tracking_claims
from rolnn.systems.base import Trajectory
from rolnn.systems.pendulum.config import (
    CIRCLES,
)
from rolnn.systems.pendulum.gains import (
    REGULATION_GAINS,
    TRACKING_GAINS,
    Gains,
    designed_regulation_gains,
    designed_tracking_gains,
)
from rolnn.systems.pendulum.mechanics import AugmentedPendulum
from rolnn.systems.pendulum.problems import (
    project_reference,
    reference_sampling_summary,
    regulation_problems,
    tracking_problems,
)
from rolnn.systems.pendulum.report import value_formatter
from rolnn.systems.pendulum.setup import PendulumSetup

REGULATION_CONTROLLERS = ("rolnn", "linear_intrusive", "pd")


TRACKING_CONTROLLERS = ("rolnn", "hybrid", "linear_intrusive", "pd")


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


def run_regulation(setup: PendulumSetup, n_trials: int = 10, seed: int = 0, duration: float | None = None,
                   controllers: tuple[str, ...] = REGULATION_CONTROLLERS, gains: Gains = REGULATION_GAINS,
                   progress: bool = True) -> ExperimentResult:
    """Regulation to random set points (paper Fig. bd_pend:regulation_errors_median_over_time) on the set-up's
    pendulum with its model (:class:`~rolnn.systems.pendulum.setup.PendulumSetup`; a pendulum of the coupling sweep:
    ``PendulumSetup.of``); ``duration`` by default the scale's."""
    if n_trials < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}")
    duration = _duration(duration, setup)
    system, model = setup.system, setup.model
    problems = regulation_problems(n_trials, seed, int(round(duration / DT)), system)
    settings = {"n_trials": n_trials, "seed": seed, "duration": duration, "quick": setup.scale.quick,
                "gains": gains.__dict__, "variant": system.variant}
    return _run(problems, controllers, gains, model, system, duration, progress, settings)


def _duration(duration: float | None, setup: PendulumSetup) -> float:
    duration = duration if duration is not None else setup.scale.control_duration
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration >= 2 * DT):
        raise ValueError(f"duration must be a finite number of seconds >= {2 * DT}, got {duration}")
    return duration


def control_headline(setup: PendulumSetup, n_trials: int = 10, seed: int = 0) -> dict:
    """The headline control numbers of chapters 03 and 04 for the set-up's model (issue 15: their spread over
    training seeds): RO-LNN / PD median final regulation error and median time-averaged tracking error, each with
    the paper's and the designed latent gains (from the set-up's training data), on the chapters' test problems
    (``seed``); a ratio is inf where the RO-LNN median run diverged; for tracking also the lifted feedforward error
    of the model on the circles (:func:`rolnn.evaluation.feedforward_error`, medians over the circles). Where no
    test problem can be drawn for the model (e.g. no circle inside its latent box: a RuntimeError of the sampler),
    that task holds ``"error"`` instead of numbers."""
    model, scale = setup.model, setup.scale
    out: dict = {"variant": setup.variant, "n_trials": n_trials, "seed": seed, "quick": scale.quick}
    runs = {
        "regulation": (run_regulation, REGULATION_GAINS, designed_regulation_gains(model, setup.q_train), "final"),
        "tracking": (run_tracking, TRACKING_GAINS, designed_tracking_gains(model, setup.q_train), "time_average"),
    }
    for task, (run, paper_gains, designed, measure) in runs.items():
        try:
            res = run(setup, n_trials, seed, controllers=("rolnn", "pd"), gains=paper_gains, progress=False)
        except RuntimeError as exc:  # no test problem fits the model (e.g. no circle inside its latent box)
            out[task] = {"measure": measure, "error": f"{type(exc).__name__}: {exc}"}
            continue
        res_d = run(setup, n_trials, seed, controllers=("rolnn",), gains=designed, progress=False)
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
            ff = [feedforward_error(model, setup.system, ref, res.t[::50]) for ref in res.references]
            out[task]["feedforward_error"] = {k: float(np.median([f[k] for f in ff])) for k in
                                              ("median_relative", "nominal_median_relative", "floor_median_relative")}
    return out


def regulation_consequence(setup: PendulumSetup, n_trials: int = 10, seed: int = 0, duration: float = 5.0) -> dict:
    """What a projection means for control (DESIGN section 9): RO-LNN (designed gains, from the set-up's training
    data) and PD regulation on ``n_trials`` set points, their median final errors and ratio, and the lift floor of
    the holding force at the set points (the part of g(q_d) outside the range of d rho^T; median over set points)."""
    model, system = setup.model, setup.system
    gains = designed_regulation_gains(model, setup.q_train)
    res = run_regulation(setup, n_trials, seed, duration, controllers=("rolnn", "pd"), gains=gains, progress=False)
    stats = {name: error_statistics(e, res.t) for name, e in res.errors.items()}
    floor = [feedforward_error(model, system, ref, np.array([0.0]))["floor_median_relative"]
             for ref in res.references]
    final = {name: st["final"]["median"] for name, st in stats.items()}
    return {"final_error_median": final, "ratio_to_pd": final["rolnn"] / final["pd"],
            "n_diverged": {name: st["n_diverged"] for name, st in stats.items()},
            "lift_floor_median": float(np.median(floor)),
            "designed_gains": {"Kp": gains.latent_kp, "Kd": gains.latent_kd},
            "n_trials": n_trials, "seed": seed, "duration": duration}


_TRACKING_PROBLEMS: dict[tuple, tuple[object, tuple[list, list[dict]]]] = {}
"""The last tracking problems drawn (keyed by their arguments and the model's identity; the model is kept with
them so that its id cannot be reused by another object while the entry lives)."""


def run_tracking(setup: PendulumSetup, n_trials: int = 10, seed: int = 0, duration: float | None = None,
                 controllers: tuple[str, ...] = TRACKING_CONTROLLERS, projected: bool = False,
                 gains: Gains = TRACKING_GAINS, progress: bool = True) -> ExperimentResult:
    """Tracking of task-space circles (paper Figs. bd_pend:tracking_errors_median_over_time and following) on the
    set-up's pendulum with its model, the circles drawn inside the paper-scale training data (its joint box and the
    model's latent box, :func:`~rolnn.systems.pendulum.problems.tracking_problems`).

    ``projected=True`` tracks the reference projected onto the learned submanifold, phi(rho(q_d))."""
    if n_trials < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}")
    duration = _duration(duration, setup)
    system, model = setup.system, setup.model
    n_steps = int(round(duration / DT))
    key = (n_trials, seed, n_steps, system.variant, id(model), CIRCLES)
    if key not in _TRACKING_PROBLEMS:  # drawing them takes ~1 s per circle at paper scale; the chapter asks 3 times
        latent_box = setup.latent_box if CIRCLES.max_latent_outside < 1.0 else None
        _TRACKING_PROBLEMS.clear()
        _TRACKING_PROBLEMS[key] = (model, tracking_problems(n_trials, seed, n_steps, system, setup.joint_box,
                                                            latent_box=latent_box))
    problems, circles = _TRACKING_PROBLEMS[key][1]
    circles = [dict(c) for c in circles]
    if projected:
        problems = [(q0, qd0, project_reference(model, ref)) for q0, qd0, ref in problems]
    settings = {"n_trials": n_trials, "seed": seed, "duration": duration, "quick": setup.scale.quick,
                "projected": projected, "gains": gains.__dict__, "variant": system.variant,
                "circles": CIRCLES.__dict__}
    res = _run(problems, controllers, gains, model, system, duration, progress, settings)
    res.extra["circles"] = circles
    res.extra["reference_sampling"] = reference_sampling_summary(circles)
    return res


def consecutive_regulation(setup: PendulumSetup, controllers: tuple[str, ...] = REGULATION_CONTROLLERS,
                           n_refs: int = 3, segment: float = 3.0, seed: int = 1, gains: Gains = REGULATION_GAINS
                           ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Paper Fig. bd_pend:regulation_pend_dofs: one run through ``n_refs`` consecutive set points held for
    ``segment`` s each, on the set-up's pendulum with its model. Returns t (T,), the pendulum reference (T, 3) and
    each controller's pendulum DoFs (augmented, rad) up to its end (shorter if it diverged)."""
    system, model = setup.system, setup.model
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


PAPER_EPOCHS = 2000
"""The paper's training budget: a chapter's claims carry a note when its model has trained fewer epochs."""


def with_designed(res: ExperimentResult, res_d: ExperimentResult) -> tuple[dict[str, np.ndarray], dict[str, list[int]]]:
    """The errors of ``res`` plus those of the RO-LNN run with the designed gains (``res_d``) as ``rolnn_designed``,
    and the diverged runs of each controller (their indices)."""
    errors = {**res.errors, "rolnn_designed": res_d.errors["rolnn"]}
    return errors, {**res.diverged, "rolnn_designed": res_d.diverged["rolnn"]}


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


def tracking_coverage(setup: PendulumSetup, res: ExperimentResult, res_d: ExperimentResult) -> list[dict]:
    """Chapter 04's diagnosis, per circle: the reference against the training data's latent box
    (:func:`rolnn.evaluation.latent_coverage`, every 10th state), the lifted feedforward error (every 50th), and
    which controllers diverged on it."""
    model, system, box = setup.model, setup.system, setup.latent_box  # the paper-scale data, as the sampler uses
    out = []
    for i, (ref, c) in enumerate(zip(res.references, res.extra["circles"], strict=True)):
        n = res.t.size
        cov = latent_coverage(model, box.q_train, box.qd_train, ref.q[:n:10], ref.qd[:n:10])
        ff = feedforward_error(model, system, ref, res.t[::50])
        out.append({**cov, "feedforward_error": ff, "frequency": c["frequency"], "radius": c["radius"],
                    "diverged": {"rolnn": i in res.diverged["rolnn"], "rolnn_designed": i in res_d.diverged["rolnn"],
                                 "hybrid": i in res.diverged["hybrid"]}})
    return out


def control_claims(setup: PendulumSetup, n_trials: int = 10, seed: int = 0) -> dict:
    """The control claims of chapters 03 and 04 for the set-up's model (issue 30: each claim per training seed),
    computed as those chapters compute them, on their test problems (``seed``) with their controllers, the paper's
    and the designed gains (App. gains from the set-up's training data): regulation (``regulation_claims``: RO-LNN
    below PD with either gains, linear-intrusive below PD and fastest) and tracking (``tracking_claims``: RO-LNN
    below PD, the hybrid lowest, original vs projected reference). Returns the claims (``Claim.to_dict``) and the
    medians."""
    model, q_train = setup.model, setup.q_train
    run = dict(n_trials=n_trials, seed=seed, progress=False)
    reg = run_regulation(setup, **run)
    reg_d = run_regulation(setup, **run, controllers=("rolnn",), gains=designed_regulation_gains(model, q_train))
    errors, diverged = with_designed(reg, reg_d)
    med = {k: error_statistics(e, reg.t)["final"]["median"] for k, e in errors.items()}
    settle = {k: float(np.median(settling_time(e, reg.t))) for k, e in errors.items()}
    claims = regulation_claims(med, settle, value_formatter(diverged, n_trials))
    trk = run_tracking(setup, **run)
    trk_p = run_tracking(setup, **run, projected=True, controllers=("rolnn",))
    trk_d = run_tracking(setup, **run, controllers=("rolnn",), gains=designed_tracking_gains(model, q_train))
    t_errors, t_diverged = with_designed(trk, trk_d)
    avg = {k: error_statistics(e, trk.t)["time_average"]["median"] for k, e in t_errors.items()}
    projected = error_statistics(trk_p.errors["rolnn"], trk.t)["time_average"]["median"]
    claims += tracking_claims(avg, projected, len(trk_p.diverged["rolnn"]), n_trials,
                              value_formatter(t_diverged, n_trials))
    return {"n_trials": n_trials, "seed": seed, "quick": setup.scale.quick, "claims": [c.to_dict() for c in claims],
            "regulation_final_median": med, "tracking_time_average_median": avg,
            "tracking_projected_median": projected,
            "diverged": {"regulation": diverged, "tracking": t_diverged}}
