"""Sweeps and multi-seed trainings through Dask (DESIGN section 9): when does the RO-LNN learn M-orthogonal fibres?

Each :class:`SweepTask` is one independent, resumable training: it writes its own folder (checkpoints, log, a
manifest) and, when done, ``result.json`` keyed by a hash of the task; a rerun skips tasks whose result matches and
resumes unfinished ones from their last checkpoint. :func:`run_sweep` groups the tasks that can share an
optimiser step and submits the groups through the generic runner (:mod:`rolnn.runner`: a ``LocalCluster`` of
single-threaded worker processes by default, or a running scheduler at ``address``, e.g. dask-jobqueue's on a
SLURM cluster). A task that fails is reported in the returned ``failures`` (with its error), never dropped.

``python -m rolnn sweep exact`` writes the part that needs no training: the exact residual angle of the
Euclidean-orthogonal projection onto the ideal manifold against the coupling (``results/orthogonality.json``).
``python -m rolnn sweep coupling`` trains the coupling sweep.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from rolnn.paths import read_json
from rolnn.runner import Unit, run_each, run_units, single_threaded

COUPLINGS = (0.0, 0.05, 0.1, 0.2, 0.4)
"""The coupling values of the sweep (the amplitude of the pendulum in the observed mesh coordinates)."""


RECIPE = {"batch_size": 128, "amsgrad": True}
"""The recipe of every sweep task, that of the paper run (training.PAPER_PENDULUM_SETTINGS), over a shorter budget."""


CHANGES: dict[str, tuple[dict, str]] = {
    "more_steps": ({"batch_size": 32, "lr_ae": 5e-2},
                   "4x the optimiser steps per epoch (batch 32) and the authors' AE learning rate 5e-2"),
    "lnn_x10": ({"lnn_weight": 10.0}, "the two LNN terms of eq. loss_RO_LNN weighted 10x against l_AE"),
    "horizon_50": ({"horizon": 50}, "windows of H = 50 steps (5x the paper's), over 1/5 of the epochs: equal compute"),
    "accel": ({"accel_weight": 1e-3},
              "an acceleration-level term (ROLNN.acceleration_loss): the LNN's latent acceleration under d phi^T tau "
              "against the measured d rho qdd + d2rho[qd, qd], weight 1e-3 (on the trained paper model the term "
              "is then as large as the whole eq. loss_RO_LNN)"),
    "accel_x10": ({"accel_weight": 1e-2},
                  "the acceleration-level term of `accel` with 10x its weight (1e-2): it dominates the loss"),
}
"""Training changes that might carry the M signal into the fibres (DESIGN section 9): name -> (settings over the
recipe, what it is). Each runs at the sweep's budget in epochs, except where its note says otherwise."""


def sweep_tasks(couplings: tuple[float, ...], seeds: tuple[int, ...], epochs: int, snapshot_every: int,
                change: str | None = None, init: str = "") -> list[SweepTask]:
    """The tasks of the coupling sweep (``change=None``: the recipe) or of a training change, one per coupling and
    seed; horizon_50 trains epochs // 5 epochs (its windows cost 5x). ``init`` (a committed model): fine-tunes
    from it, named ``ft_...``."""
    extra = {} if change is None else CHANGES[change][0]
    n_epochs = max(1, epochs // 5) if change == "horizon_50" else epochs
    every = max(1, snapshot_every // 5) if change == "horizon_50" else snapshot_every
    prefix = ("ft_" if init else "") + ("" if change is None else f"{change}_")
    return [SweepTask(f"{prefix}c{c:g}_s{s}", coupling=c, seed=s, init=init,
                      settings={**RECIPE, **extra, "epochs": n_epochs,
                                "snapshots": tuple(range(0, n_epochs + 1, every))})
            for c in couplings for s in seeds]


@dataclass(frozen=True)
class SweepTask:
    """One training of a sweep: the pendulum with ``coupling``, a seed, and overrides of the training settings and
    model config (``TrainSettings`` / ``ModelConfig`` field names); ``quick_data`` uses the small data sets."""

    name: str
    coupling: float = 0.0
    seed: int = 0
    settings: dict = field(default_factory=dict)
    model: dict = field(default_factory=dict)
    quick_data: bool = False
    n_angle_samples: int = 1000
    n_control_trials: int = 10
    init: str = ""
    """A committed model (path from the project root, or absolute; verified by its manifest) the training starts
    from instead of a fresh initialisation: a fine-tune with the task's settings (its model config is the init's)."""
    split: str = "test"
    """The held-out states the result is scored on: "test" (the chapters' test set) or "validation"
    (config.VALIDATION_SET, where recipes are chosen)."""

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise ValueError(f"task name {self.name!r} must be a plain folder name")
        if self.split not in ("test", "validation"):
            raise ValueError(f"task {self.name}: split must be 'test' or 'validation', got {self.split!r}")

    def key(self) -> str:
        """sha256 of the task's definition: a result is reused only for the same task (``split`` enters only where
        it is not the default, so that the results of tasks defined before it existed stay valid)."""
        d = asdict(self)
        if d["split"] == "test":
            del d["split"]
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()


def _stats_deg(rad: np.ndarray) -> dict[str, float]:
    deg = np.degrees(np.asarray(rad, dtype=float))
    return {"median": float(np.median(deg)), "q25": float(np.percentile(deg, 25)),
            "q75": float(np.percentile(deg, 75))}


def _settings_of(task: SweepTask) -> object:
    from rolnn.core.training import TrainSettings

    return TrainSettings(**{**TrainSettings().to_dict(), "seed": task.seed, **task.settings})


def _finished(task: SweepTask, root: str | Path) -> dict | None:
    """The task's result if ``root / task.name / result.json`` holds one for this very task, else None."""
    result_path = Path(root) / task.name / "result.json"
    if result_path.is_file():
        try:
            done = json.loads(result_path.read_text())
            if done.get("task_key") == task.key():
                return {**done, "skipped": True}
        except ValueError:
            pass  # an unreadable result is recomputed
    return None


def _prepare(task: SweepTask, root: str | Path) -> tuple:
    """The data, settings, model config and training run (a RunSpec) of one task."""
    from rolnn.core.model import ROLNN, ModelConfig
    from rolnn.core.training import RunSpec, make_windows
    from rolnn.systems.pendulum.config import PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset

    out = Path(root) / task.name
    params = PendulumParams(coupling=task.coupling)
    ds = generate_dataset(pendulum_scale(task.quick_data).train_set, params, progress=False, workers=1)
    s = _settings_of(task)
    init = None
    if task.init:
        from rolnn.paths import project_root

        init_path = Path(task.init) if Path(task.init).is_absolute() else project_root() / task.init
        init = ROLNN.load(init_path)
        cfg = init.config
    else:
        cfg = ModelConfig(**{**ModelConfig().to_dict(), "seed": task.seed, **task.model})
    windows = make_windows(ds, s.n_windows, s.horizon, s.seed)
    spec = RunSpec(windows, out, s, cfg, manifest=out / "MANIFEST.json",
                   system={"name": "pendulum", "variant": params.variant, "params": params.to_dict()},
                   init=init, init_record=task.init or None)
    return params, ds, s, spec


def score_models(final: Path, snapshots: list[Path], manifest: Path, params: object, held: object,
                 n_angle_samples: int, seed: int) -> dict:
    """The validation or test scores of one trained model ``final`` and its ``snapshots`` (``epoch_NNNN.pt``
    files, verified by ``manifest``) on the held-out data set ``held`` (DataSettings) of the pendulum ``params``:
    the learned residual angle 90 deg - alpha at ``n_angle_samples`` states (median etc., per snapshot too), the
    exact one of the Euclidean-orthogonal projection, the latent dynamics checks per snapshot
    (``rolnn.evaluation.dynamics_summary`` at 200 of the states), the open-loop joint-angle prediction at 0.1 / 0.5
    / 1 s and the reconstruction error. The scorer of every sweep task and of the recipe study's longer
    comparison (``recipes.score_run_at``)."""
    import torch

    from rolnn.core.model import ROLNN
    from rolnn.core.training import DT
    from rolnn.evaluation import (
        dynamics_summary,
        prediction_check,
        reconstruction_rmse,
        riemannian_angles,
    )
    from rolnn.systems.pendulum.analysis import ideal_projection_residual_angles
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

    system = AugmentedPendulum(params)
    model64 = ROLNN.load(final, manifest=manifest, dtype=torch.float64)
    test = generate_dataset(held, params, progress=False, workers=1)
    q, qd = test.q.reshape(-1, system.n), test.qd.reshape(-1, system.n)
    pick = np.random.default_rng(seed).choice(q.shape[0], size=min(n_angle_samples, q.shape[0]), replace=False)
    learned = np.pi / 2 - riemannian_angles(model64, system, q[pick], qd[pick])
    exact = ideal_projection_residual_angles(system, q[pick], qd[pick])
    by_epoch = {}  # the residual angle of every snapshot: whether the angle has plateaued at the end of the run
    dynamics = {}  # and the latent dynamics against the true system pulled back (rolnn.evaluation.dynamics)
    tau = test.tau.reshape(-1, system.n)
    dyn_pick = pick[:200]
    for snap in sorted(snapshots):
        m = ROLNN.load(snap, manifest=manifest, dtype=torch.float64)
        epoch = str(int(snap.stem.split("_")[1]))
        by_epoch[epoch] = _stats_deg(np.pi / 2 - riemannian_angles(m, system, q[pick], qd[pick]))
        dynamics[epoch] = dynamics_summary(m, system, q[dyn_pick], qd[dyn_pick], tau[dyn_pick])
    horizons = tuple(h for h in (0.1, 0.5, 1.0) if round(h / DT) < test.q.shape[1])
    prediction = prediction_check(model64, test.q, test.qd, test.tau, DT, horizons, n_starts=20, seed=seed,
                                  coordinates=lambda x: system.h_inv(x)[..., :3])
    rec_q, rec_qd = reconstruction_rmse(model64, test.q, test.qd)
    return {"learned_residual_deg": _stats_deg(learned), "learned_residual_deg_by_epoch": by_epoch,
            "dynamics_by_epoch": dynamics, "final_prediction_joint_angles_rad": prediction,
            "euclidean_residual_deg": _stats_deg(exact), "test_reconstruction_rmse": {"q": rec_q, "qd": rec_qd}}


def _evaluate(task: SweepTask, root: str | Path, params: object, ds: object, s: object, log: list[dict],
              t0: float) -> dict:
    """The result of a trained task (written to ``result.json``): :func:`score_models` of its final model and
    snapshots on test (or validation) states, loss, regulation, epochs, time."""
    import torch

    from rolnn.core.model import ROLNN
    from rolnn.systems.pendulum.config import pendulum_scale
    from rolnn.systems.pendulum.experiments import regulation_consequence
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    out = Path(root) / task.name
    if log[-1]["epoch"] < s.epochs:
        raise RuntimeError(f"task {task.name} stopped at epoch {log[-1]['epoch']} of {s.epochs}")
    scale = pendulum_scale(task.quick_data)
    held = scale.validation_set if task.split == "validation" else scale.test_set
    scores = score_models(out / "final.pt", list(out.glob("epoch_*.pt")), out / "MANIFEST.json", params, held,
                          task.n_angle_samples, task.seed)
    losses = [float(e["total"]) for e in log]
    result = {"task": asdict(task), "task_key": task.key(), "epochs": int(log[-1]["epoch"]), "split": task.split,
              "final_loss": losses[-1], "learned_residual_deg": scores["learned_residual_deg"],
              "learned_residual_deg_by_epoch": scores["learned_residual_deg_by_epoch"], "loss_by_epoch": losses,
              **{k: scores[k] for k in ("dynamics_by_epoch", "final_prediction_joint_angles_rad",
                                        "euclidean_residual_deg", "test_reconstruction_rmse")},
              "seconds": time.perf_counter() - t0,
              "training_seconds": float(sum(e["seconds"] for e in log)),
              "trained_with": max(int(e.get("ensemble", 1)) for e in log)}
    if task.n_control_trials > 0:
        model64 = ROLNN.load(out / "final.pt", manifest=out / "MANIFEST.json", dtype=torch.float64)
        setup = PendulumSetup.of(AugmentedPendulum(params), model64, pendulum_scale(task.quick_data), train=ds)
        result["regulation"] = regulation_consequence(setup, n_trials=task.n_control_trials, seed=task.seed,
                                                      duration=1.0 if task.quick_data else 5.0)
    result_path = out / "result.json"
    tmp = result_path.with_name("result.json.tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, result_path)
    return {**result, "skipped": False}


def run_group(tasks: list[SweepTask], root: str | Path, max_seconds: float | None = None) -> dict[str, dict | str]:
    """Train (or resume, or skip) tasks that can share an optimiser step (:func:`ensemble_key`) together, as one
    ensemble (:func:`rolnn.core.training.train_ensemble`: each task's run is what it would be alone, to round-off;
    its log's ``seconds`` is the shared wall time), then evaluate each. Returns, per task name, its result or, for a
    task that failed (its data, its training or its evaluation), the error as a string: one task's failure leaves
    the others' results. ``max_seconds``: stop the training cleanly after this long (checkpointed; the unfinished
    tasks are reported as failures that a rerun resumes)."""
    single_threaded()
    import torch

    from rolnn.core.training import train_ensemble

    torch.set_num_threads(1)  # one thread per worker: workers, not threads, use the cores
    out: dict[str, dict | str] = {}
    todo = []
    t0 = time.perf_counter()
    for task in tasks:
        done = _finished(task, root)
        if done is not None:
            out[task.name] = done
            continue
        try:
            todo.append((task, *_prepare(task, root)))
        except Exception as exc:  # noqa: BLE001 - every failure is reported with its task
            out[task.name] = f"{type(exc).__name__}: {exc}"
    if todo:
        trained = train_ensemble([spec for *_, spec in todo], progress=False, max_seconds=max_seconds)
        for (task, params, ds, s, _), res in zip(todo, trained, strict=True):
            if res.error is not None:
                out[task.name] = f"FloatingPointError: {res.error}"
                continue
            try:
                out[task.name] = _evaluate(task, root, params, ds, s, res.log, t0)
            except Exception as exc:  # noqa: BLE001
                out[task.name] = f"{type(exc).__name__}: {exc}"
    return out


def run_task(task: SweepTask, root: str | Path) -> dict:
    """Train (or resume, or skip) one task in ``root / task.name`` and return its result (:func:`run_group` of one
    task; raises its error)."""
    res = run_group([task], root)[task.name]
    if isinstance(res, str):
        raise RuntimeError(res)
    return res


def ensemble_key(task: SweepTask) -> str:
    """Tasks with the same key can train in one ensemble: the settings the runs of an ensemble share
    (rolnn.core.training: windows count and horizon, batch, step, hold), the architecture and the data scale. Tasks
    with the acceleration term (evaluated per run) are kept alone."""
    from rolnn.core.model import ModelConfig

    s = _settings_of(task)
    if s.accel_weight > 0.0:
        return f"alone:{task.name}"
    cfg = ModelConfig(**{**ModelConfig().to_dict(), **task.model}).to_dict()
    arch = task.init or [cfg[k] for k in ("dims", "hidden", "activation_t", "n_inputs", "actuation_hidden")]
    shared = (s.n_windows, s.horizon, s.batch_size, s.dt, s.hold, task.quick_data, arch)
    return hashlib.sha256(json.dumps(shared, default=str).encode()).hexdigest()


ENSEMBLE_MAX = 4
"""The largest ensemble :func:`run_sweep` forms by default: measured per-model throughput on one thread (make bench,
December 18, 2026) 1.0 / 1.04 / 1.09 / 1.09x at K = 1 / 2 / 4 / 8 for batch 128, 1.0 / 1.09 / 1.12 / 1.19x for batch
32: beyond 4 the gain is small and a failure of the group's process costs more runs."""


def group_tasks(tasks: list[SweepTask], ensemble: int) -> list[list[SweepTask]]:
    """Tasks in groups of at most ``ensemble`` that share an :func:`ensemble_key`, in the order given (each group
    as balanced as the count allows)."""
    if ensemble < 1:
        raise ValueError(f"ensemble must be >= 1, got {ensemble}")
    by_key: dict[str, list[SweepTask]] = {}
    for t in tasks:
        by_key.setdefault(ensemble_key(t), []).append(t)
    groups = []
    for same in by_key.values():
        n_groups = -(-len(same) // ensemble)
        groups += [same[i::n_groups] for i in range(n_groups)]
    return groups


def run_control(task: SweepTask, root: str | Path, n_trials: int = 10, seed: int = 0) -> dict:
    """The headline control numbers (experiments.control_headline: regulation and tracking, RO-LNN / PD with
    the paper's and the designed gains, on the chapters' test problems ``seed``) of a finished task's final
    model, written to ``root / task.name / control.json``; reused while the model file and the settings match.
    Only for couplings that are a named variant (0: paper, 0.4: coupled), whose training sets the tracking
    references are drawn inside."""
    single_threaded()
    import torch

    from rolnn.core.checkpoints import sha256_file
    from rolnn.core.model import ROLNN
    from rolnn.systems.pendulum.config import PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.experiments import control_headline
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    torch.set_num_threads(1)
    out = Path(root) / task.name
    params = PendulumParams(coupling=task.coupling)
    if params.variant == "custom":
        raise ValueError(f"task {task.name}: coupling {task.coupling} is not a named pendulum variant; the control "
                         "headline needs its references drawn in a variant's training data (couplings 0 and 0.4)")
    final = out / "final.pt"
    if not final.is_file():
        raise FileNotFoundError(f"task {task.name} has no final model {final}; train it first (python -m rolnn sweep "
                                "coupling ...)")
    key = hashlib.sha256(json.dumps({"model": sha256_file(final), "n_trials": n_trials, "seed": seed,
                                     "quick": task.quick_data}).encode()).hexdigest()
    path = out / "control.json"
    if path.is_file():
        try:
            done = json.loads(path.read_text())
            if done.get("control_key") == key:
                return {**done, "skipped": True}
        except ValueError:
            pass
    t0 = time.perf_counter()
    model = ROLNN.load(final, manifest=out / "MANIFEST.json", dtype=torch.float64)
    ds = generate_dataset(pendulum_scale(task.quick_data).train_set, params, progress=False, workers=1)
    res = {"control_key": key, "task": task.name, "epochs": json.loads(final.with_suffix(".json").read_text())["epoch"],
           **control_headline(PendulumSetup.of(AugmentedPendulum(params), model, pendulum_scale(task.quick_data),
                                               train=ds), n_trials=n_trials, seed=seed)}
    res["seconds"] = time.perf_counter() - t0
    tmp = path.with_name("control.json.tmp")
    tmp.write_text(json.dumps(res, indent=2))
    os.replace(tmp, path)
    return {**res, "skipped": False}


def run_sweep(tasks: list[SweepTask], root: str | Path, address: str | None = None,
              n_workers: int | None = None, fn: object = None, ensemble: int | None = None,
              after: dict[str, str] | None = None, group_fn: object = None) -> dict:
    """Run ``tasks`` as Dask tasks (a LocalCluster with ``n_workers`` single-threaded worker processes, default one
    per core, or the scheduler at ``address``): ``fn(task, root)`` each, e.g. :func:`run_control`, or by default the
    training: tasks that can share an optimiser step in groups of up to ``ensemble`` (:func:`group_tasks`), each
    group one Dask task (``group_fn``, default :func:`run_group`). ``ensemble=None``: on a local cluster, as many per
    group as fill the workers once, at most :data:`ENSEMBLE_MAX`; with ``address``, 1 (the cluster's size is not
    known here). ``after``: task name -> the name of an earlier task whose group must finish first (e.g. a task
    that starts from another's snapshot). Returns ``{"results": {name: result}, "failures": {name: error}}``; every
    task appears in exactly one."""
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise ValueError(f"task names must be unique, got {names}")
    after = dict(after or {})
    for name, first in after.items():
        if name not in names or first not in names or names.index(first) >= names.index(name):
            raise ValueError(f"after: {name!r} waits for {first!r}, but both must be tasks and {first!r} earlier")
    if fn is not None and after:
        raise ValueError("after orders training groups; it does not apply to a per-task fn")
    if fn is not None:
        return run_each(tasks, fn, str(root), address=address, n_workers=n_workers)
    group_fn = group_fn or run_group
    if ensemble is None:
        workers = n_workers or (os.cpu_count() or 1) if address is None else len(tasks)
        ensemble = max(1, min(ENSEMBLE_MAX, -(-len(tasks) // max(workers, 1))))
    groups = group_tasks([t for t in tasks if t.name not in after], ensemble)
    groups += group_tasks([t for t in tasks if t.name in after], 1)  # each waits for its own first task
    units = [Unit(f"rolnn-train-{'+'.join(t.name for t in g)[:80]}-"
                  f"{hashlib.sha256(''.join(t.key() for t in g).encode()).hexdigest()[:12]}",
                  group_fn, (g, str(root)), tuple(t.name for t in g),
                  tuple(after[t.name] for t in g if t.name in after)) for g in groups]
    return run_units(units, address=address, n_workers=n_workers, grouped=True)


def exact_angles(couplings: tuple[float, ...] = COUPLINGS, quick: bool = False, n_samples: int = 1000,
                 seed: int = 0) -> dict:
    """The no-training part of the sweep: median and quartiles of the exact residual angle of the
    Euclidean-orthogonal projection onto the ideal manifold, over test states, for each coupling."""
    from rolnn.systems.pendulum.analysis import ideal_projection_residual_angles
    from rolnn.systems.pendulum.config import PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

    out = {}
    for c in couplings:
        params = PendulumParams(coupling=c)
        system = AugmentedPendulum(params)
        test = generate_dataset(pendulum_scale(quick).test_set, params, progress=False)
        q, qd = test.q.reshape(-1, system.n), test.qd.reshape(-1, system.n)
        pick = np.random.default_rng(seed).choice(q.shape[0], size=min(n_samples, q.shape[0]), replace=False)
        out[str(c)] = _stats_deg(ideal_projection_residual_angles(system, q[pick], qd[pick]))
    return {"quick": quick, "n_samples": n_samples, "euclidean_residual_deg_by_coupling": out}


def name_parts(name: str) -> tuple[bool, str | None]:
    """(fine-tune?, change or None) of a task name ``[ft_][change_]c{coupling}_s{seed}``; the longest change
    name that fits wins (``accel_x10_c0_s0`` is of ``accel_x10``, not ``accel``)."""
    fine_tune = name.startswith("ft_")
    bare = name[3:] if fine_tune else name
    fits = [k for k in CHANGES if bare.startswith(f"{k}_c")]
    return fine_tune, max(fits, key=len) if fits else None


def task_rows(summary: dict, change: str | None = None, seeds: tuple[int, ...] = (0,), finetuned: bool = False
              ) -> list[dict]:
    """The finished tasks of ``results/orthogonality.json`` (``summary``) of the recipe (``change=None``) or of a
    training change, for ``seeds``, sorted by coupling then seed: one flat row each (coupling, seed, epochs, the
    exact and learned median residual angles [deg] with quartiles, the angle per snapshot, the RO-LNN / PD
    regulation ratio, the lift floor, the test reconstruction RMSE, training minutes, the task's settings, the
    control headline of :func:`run_control` where computed (else None) and ``compute_epochs``: its epochs in recipe
    epochs of equal compute, epochs x H / 10, the same windows per epoch). ``finetuned``: the tasks
    that start from a committed model (``ft_...``) instead."""
    runs = summary.get("coupling_sweep", {}).get("results", {})
    rows = []
    for name, r in runs.items():
        if name_parts(name) != (finetuned, change):
            continue
        if r["task"]["seed"] not in seeds:
            continue
        reg = r.get("regulation", {})
        rows.append({"name": name, "coupling": float(r["task"]["coupling"]), "seed": int(r["task"]["seed"]),
                     "epochs": int(r["epochs"]), "exact": r["euclidean_residual_deg"],
                     "learned": r["learned_residual_deg"],
                     "by_epoch": {int(k): v["median"] for k, v in r.get("learned_residual_deg_by_epoch", {}).items()},
                     "by_epoch_stats": {int(k): v for k, v in r.get("learned_residual_deg_by_epoch", {}).items()},
                     "ratio_to_pd": reg.get("ratio_to_pd", float("nan")),
                     "lift_floor": reg.get("lift_floor_median", float("nan")),
                     "reconstruction_rmse": r.get("test_reconstruction_rmse", {}),
                     "training_minutes": r["training_seconds"] / 60, "settings": r["task"].get("settings", {}),
                     "control": r.get("control"),
                     "compute_epochs": int(r["epochs"]) * int(r["task"].get("settings", {}).get("horizon", 10)) // 10})
    return sorted(rows, key=lambda row: (row["coupling"], row["seed"]))


def merge_into_summary(path: Path, update: dict | None = None, failures: dict | None = None,
                       exact: dict | None = None) -> dict:
    """Merge task results (name -> result), failures (name -> error) and/or exact angles into the summary JSON at
    ``path``, under a file lock and re-read at write time, so that sweeps run side by side (e.g. the recipe and a
    change) never lose each other's entries; a task's latest outcome replaces its earlier one. Returns the summary."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        summary = read_json(path, "rerun `python -m rolnn sweep gather` on the task folders") if path.is_file() else {}
        if exact is not None:
            summary["exact"] = exact
        if update or failures:
            merged = summary.setdefault("coupling_sweep", {"results": {}, "failures": {}})
            for name, res in (update or {}).items():
                merged["results"][name] = res
                merged["failures"].pop(name, None)
                if "control" in res:  # a control headline that now exists supersedes its failed run
                    merged["failures"].pop(f"control:{name}", None)
            for name, err in (failures or {}).items():
                merged["failures"][name] = err
                merged["results"].pop(name, None)
            merged["changes"] = {k: {"settings": v[0], "what": v[1]} for k, v in CHANGES.items()}
            merged["recipe"] = RECIPE
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(summary, indent=2))
        os.replace(tmp, path)
    return summary


def gather(root: Path) -> dict[str, dict]:
    """The results of every finished task under ``root`` (its ``*/result.json``, with its control headline
    ``control.json`` under ``"control"`` where :func:`run_control` wrote one), by task name."""
    out = {}
    for f in sorted(Path(root).glob("*/result.json")):
        r = read_json(f, "rerun its task (delete the file first)")
        control = f.with_name("control.json")
        if control.is_file():
            r["control"] = read_json(control, "rerun its task's control headline (delete the file first)")
        out[r["task"]["name"]] = r
    return out


def main(argv: list[str] | None = None) -> int:
    from rolnn.paths import project_root, results_dir

    ap = argparse.ArgumentParser(description="The coupling sweep (does training find M-orthogonal fibres?), Dask.")
    sub = ap.add_subparsers(dest="what", required=True)
    ex = sub.add_parser("exact", help="exact Euclidean-vs-M residual angles, no training (results/orthogonality.json)")
    ex.add_argument("--quick", action="store_true")
    tr = sub.add_parser("coupling", help="train one model per coupling and seed (resumable)")
    tr.add_argument("--values", type=float, nargs="+", default=list(COUPLINGS))
    tr.add_argument("--change", choices=["recipe", *sorted(CHANGES)], nargs="+", default=["recipe"],
                    help="the recipe and/or training changes of the sweep, queued in this order (a change's "
                         "task names get its prefix)")
    tr.add_argument("--seeds", type=int, nargs="+", default=[0])
    tr.add_argument("--init", default="", help="fine-tune from a committed model (path from the project root)")
    tr.add_argument("--epochs", type=int, default=2000)
    tr.add_argument("--snapshot-every", type=int, default=50, help="epochs between snapshots (the angle curve)")
    tr.add_argument("--root", type=Path, default=None, help="default: data/sweeps/coupling")
    tr.add_argument("--address", default=None, help="a Dask scheduler (default: a LocalCluster)")
    tr.add_argument("--workers", type=int, default=None)
    tr.add_argument("--ensemble", type=int, default=None,
                    help="train up to this many compatible tasks in one process, one batched step for all (default: "
                         f"as many as fill the workers once, at most {ENSEMBLE_MAX}; 1: each task alone)")
    co = sub.add_parser("control", help="the headline control numbers (regulation and tracking ratios to PD) of "
                                         "finished tasks at coupling 0 or 0.4 (control.json in each task folder)")
    co.add_argument("names", nargs="+", help="task names (folders under --root)")
    co.add_argument("--trials", type=int, default=10)
    co.add_argument("--root", type=Path, default=None, help="default: data/sweeps/coupling")
    co.add_argument("--address", default=None, help="a Dask scheduler (default: a LocalCluster)")
    co.add_argument("--workers", type=int, default=None)
    ga = sub.add_parser("gather", help="merge every finished task's result.json under --root into the summary")
    ga.add_argument("--root", type=Path, default=None, help="default: data/sweeps/coupling")
    args = ap.parse_args(argv)
    path = results_dir() / "orthogonality.json"
    root = getattr(args, "root", None) or project_root() / "data" / "sweeps" / "coupling"
    if args.what == "exact":
        summary = merge_into_summary(path, exact=exact_angles(quick=args.quick))
        for c, st in summary["exact"]["euclidean_residual_deg_by_coupling"].items():
            print(f"coupling {c}: Euclidean-orthogonal residual angle median {st['median']:.2f} deg "
                  f"(quartiles {st['q25']:.2f} - {st['q75']:.2f})")
    elif args.what == "control":
        if args.trials < 1:
            ap.error("--trials must be positive")
        tasks = []
        for name in args.names:
            f = root / name / "result.json"
            if not f.is_file():
                ap.error(f"task {name} has no result under {root}; train it first")
            tasks.append(SweepTask(**json.loads(f.read_text())["task"]))
        n = args.trials

        def control(task: SweepTask, root: str) -> dict:
            return run_control(task, root, n_trials=n)

        control.__name__ = "control"
        out = run_sweep(tasks, root, address=args.address, n_workers=args.workers, fn=control)
        for name, err in out["failures"].items():
            print(f"FAILED {name}: {err}")
        found = gather(root)  # a failed control run is kept apart from the task's (finished) training result
        merge_into_summary(path, update={k: v for k, v in found.items() if k in out["results"]},
                           failures={f"control:{k}": v for k, v in out["failures"].items()})
        return 1 if out["failures"] else 0
    elif args.what == "gather":
        found = gather(root)
        merge_into_summary(path, update=found)
        print(f"{len(found)} finished tasks under {root} merged into {path}")
    else:
        if args.epochs < 1 or args.snapshot_every < 1:
            ap.error("--epochs and --snapshot-every must be positive")
        if args.init:  # checked here, before any worker loads data
            from rolnn.paths import project_root

            init = project_root() / args.init
            if not init.with_suffix(".pt").is_file():
                ap.error(f"--init {args.init}: no such model ({init.with_suffix('.pt')}); give a committed model's "
                         "path from the project root, e.g. data/checkpoints/pendulum_coupled/final.pt")
        tasks = [t for change in args.change
                 for t in sweep_tasks(tuple(args.values), tuple(args.seeds), args.epochs, args.snapshot_every,
                                      None if change == "recipe" else change, args.init)]
        if args.ensemble is not None and args.ensemble < 1:
            ap.error("--ensemble must be positive")
        out = run_sweep(tasks, root, address=args.address, n_workers=args.workers, ensemble=args.ensemble)
        for name, err in out["failures"].items():
            print(f"FAILED {name}: {err}")
        merge_into_summary(path, update=out["results"], failures=out["failures"])
        if out["failures"]:
            print(f"{len(out['failures'])} of {len(tasks)} tasks failed")
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
