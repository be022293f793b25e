"""The recipe study of issue 30: which training recipe makes the latent dynamics of the `paper` pendulum converge?

Every change of :data:`STUDY` trains from scratch on the `paper` variant, for seeds 0 / 1 / 2, at an **equal
training time** per task (:data:`BUDGET_MINUTES` of one core, turned into epochs with the per-epoch times of
:data:`SECONDS_PER_EPOCH`, measured on the study's machine with two workers side by side), and is scored on
**validation** data only: the residual angle and the latent-dynamics checks (``rolnn.evaluation.dynamics``) on
``config.VALIDATION_SET`` states, the open-loop joint-angle prediction on its runs, and RO-LNN / PD regulation and
tracking (``experiments.control_headline``) on the validation control problems of ``config.VALIDATION_CONTROL_SEED``.
The chapters' test states and problems are never looked at here.

Each task is a :class:`rolnn.systems.pendulum.sweep.SweepTask` in ``data/sweeps/recipes/<change>_s<seed>/``, run
through Dask by :func:`rolnn.systems.pendulum.sweep.run_sweep` (:mod:`rolnn.runner`: a LocalCluster, or
``--address`` a scheduler):
resumable, its result reused while its definition is unchanged. A longer budget (``--minutes``) continues the same
folders from their checkpoints (epochs and snapshots may change on a resume). ``two_stage`` starts from the
recipe task's own snapshot at half the budget (the recipe's first half *is* its first stage) and waits for it.

``python -m rolnn.systems.pendulum.recipes train [--minutes M] [--changes ...] [--seeds ...]`` trains and scores;
``... gather`` writes ``results/recipes.json``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
from pathlib import Path

from rolnn.systems.pendulum.sweep import SweepTask, run_control, run_group, run_sweep

RECIPE = {"batch_size": 128, "amsgrad": True}
"""The recipe: that of the committed `paper` run (training.PAPER_PENDULUM_SETTINGS), the paper's learning rates
(AE 1.5e-2, LNN 7e-4), H = 10, 4000 windows, w = 1e-5."""


STUDY: dict[str, tuple[dict, str]] = {
    "recipe": ({}, "the paper run's recipe as committed (batch 128, AMSGrad, LNN rate 7e-4, AE rate 1.5e-2, w 1e-5)"),
    "w0": ({"weight_decay": 0.0}, "no weight decay on the LNN (w = 0 in eq. loss_RO_LNN)"),
    "lnn_lr_x3": ({"lr_lnn": 2.1e-3}, "the LNN learning rate x3 (2.1e-3)"),
    "lnn_lr_x10": ({"lr_lnn": 7e-3}, "the LNN learning rate x10 (7e-3)"),
    "batch_32": ({"batch_size": 32}, "batch 32 alone (4x the optimiser steps per epoch)"),
    "ae_lr_5e-2": ({"lr_ae": 5e-2}, "the AE learning rate 5e-2 alone (the authors' public code)"),
    "two_stage": ({"horizon": 50, "freeze_ae": True},
                  "two stages: the recipe for half the time (fibres and LNN), then the AE frozen and the LNN alone "
                  "on windows of H = 50 steps for the other half"),
}
"""The changes of the study over :data:`RECIPE`: name -> (settings, what it is). ``two_stage``'s settings are those
of its second stage."""


BUDGET_MINUTES = 6.0
"""The training time of every task [min of one core, at the calibrated :data:`SECONDS_PER_EPOCH`]. The issue that
asked for the study suggests 40; the first study ran at 6 (21 tasks took 104 min on two workers, scoring included);
``--minutes`` continues the same tasks longer."""


SECONDS_PER_EPOCH = {(128, 10): 1.57, (32, 10): 2.96, (128, 50): 5.91}
"""Seconds per epoch of one single-threaded training with a second one beside it on the other core, (batch,
horizon) -> s, measured on the study's machine (2-core AMD EPYC, fused path, 4000 windows; December 18, 2026): the
conversion of :data:`BUDGET_MINUTES` into epochs. The learning rates and the weight decay do not change it. Inside
the study's Dask workers the same epochs took longer (medians 1.91, 3.52 and 8.86 s, with other work on the machine
at times): the budget is equal in epochs at these calibrated times, and each task's measured time is reported."""


SEEDS = (0, 1, 2)


CONTROL_TRIALS = 6
"""Validation control problems per task and task kind (regulation, tracking): control_headline costs about 30 s of
one core per problem (190 s for 10, December 2026)."""


def study_epochs(change: str, minutes: float = BUDGET_MINUTES) -> int:
    """The epochs of ``change`` in ``minutes`` of one core (a multiple of 4 for the recipe: its snapshots at the
    quarters; for ``two_stage``: the epochs of its second stage, in half the time)."""
    if change not in STUDY:
        raise ValueError(f"unknown change {change!r}; the study has {sorted(STUDY)}")
    if not minutes > 0:
        raise ValueError(f"minutes must be > 0, got {minutes}")
    s = {**RECIPE, **STUDY[change][0]}
    seconds = 60.0 * minutes * (0.5 if change == "two_stage" else 1.0)
    spe = SECONDS_PER_EPOCH[(s["batch_size"], s.get("horizon", 10))]
    n = max(4, round(seconds / spe))
    return n if change == "two_stage" else 4 * max(1, round(n / 4))


def first_stage_epoch(minutes: float = BUDGET_MINUTES) -> int:
    """The recipe's snapshot that ``two_stage`` continues from: half of the recipe's epochs."""
    return study_epochs("recipe", minutes) // 2


def _relative(path: Path) -> str:
    from rolnn.paths import project_root

    try:
        return str(path.resolve().relative_to(project_root().resolve()))
    except ValueError:
        return str(path.resolve())


def study_tasks(root: Path, changes: tuple[str, ...] = tuple(STUDY), seeds: tuple[int, ...] = SEEDS,
                minutes: float = BUDGET_MINUTES, quick: bool = False) -> tuple[list[SweepTask], dict[str, str]]:
    """The tasks of the study (``<change>_s<seed>``, coupling 0, validation scoring) and the ``after`` map of
    :func:`run_sweep` (``two_stage`` waits for the recipe task of its seed, which is added if missing)."""
    if "two_stage" in changes and "recipe" not in changes:
        changes = ("recipe", *changes)
    tasks, after = [], {}
    for change in [c for c in STUDY if c in changes and c != "two_stage"] + (["two_stage"] * ("two_stage" in changes)):
        n = study_epochs(change, minutes)
        # the quarters, and every 250 epochs (the windows of the convergence rule) on a long budget
        quarters = tuple(sorted({0, n // 4, n // 2, 3 * n // 4, n, *range(0, n + 1, 250)}))
        for seed in seeds:
            name = f"{change}_s{seed}"
            settings = {**RECIPE, **STUDY[change][0], "epochs": n, "snapshots": quarters}
            init = ""
            if change == "two_stage":
                init = _relative(Path(root) / f"recipe_s{seed}" / f"epoch_{first_stage_epoch(minutes):04d}.pt")
                after[name] = f"recipe_s{seed}"
            tasks.append(SweepTask(name, coupling=0.0, seed=seed, settings=settings, init=init, quick_data=quick,
                                   n_angle_samples=500, n_control_trials=0, split="validation"))
    return tasks, after


def run_study_group(tasks: list[SweepTask], root: str | Path, max_seconds: float | None = None) -> dict:
    """Train and score a group (:func:`sweep.run_group`, stopping cleanly after ``max_seconds``), then the
    validation control headline of each finished task (:func:`sweep.run_control` on the problems of
    ``config.VALIDATION_CONTROL_SEED``), under ``"control"``."""
    from rolnn.systems.pendulum.config import VALIDATION_CONTROL_SEED

    out = run_group(tasks, root, max_seconds=max_seconds)
    for task in tasks:
        if isinstance(out[task.name], str):
            continue
        try:
            trials = CONTROL_TRIALS if not task.quick_data else 2
            out[task.name] = {**out[task.name],
                              "control": run_control(task, root, n_trials=trials, seed=VALIDATION_CONTROL_SEED)}
        except Exception as exc:  # noqa: BLE001 - the failure is reported with its task
            out[task.name] = f"control: {type(exc).__name__}: {exc}"
    return out


def gather(root: Path, minutes: float = BUDGET_MINUTES) -> dict:
    """The study's summary (``results/recipes.json``): the changes, the budget, the per-epoch times and every
    finished task's result with its validation control headline (``sweep.gather``)."""
    from rolnn.systems.pendulum.config import VALIDATION_CONTROL_SEED, VALIDATION_SET
    from rolnn.systems.pendulum.sweep import gather as gather_results

    return {"budget_minutes": minutes, "seconds_per_epoch": {f"{b}x{h}": v for (b, h), v in SECONDS_PER_EPOCH.items()},
            "epochs": {c: study_epochs(c, minutes) for c in STUDY}, "first_stage_epoch": first_stage_epoch(minutes),
            "seeds": list(SEEDS), "control_trials": CONTROL_TRIALS, "validation_control_seed": VALIDATION_CONTROL_SEED,
            "validation_set": VALIDATION_SET.to_dict(), "recipe": RECIPE,
            "changes": {k: {"settings": v[0], "what": v[1]} for k, v in STUDY.items()},
            "results": gather_results(root)}


def main(argv: list[str] | None = None) -> int:
    from rolnn.paths import project_root, results_dir
    from rolnn.systems.pendulum.recipes_report import seed_claims_rows, study_rows  # the report imports this module

    ap = argparse.ArgumentParser(description="Issue 30: the recipe study (from scratch, equal time, validation).")
    sub = ap.add_subparsers(dest="what", required=True)
    tr = sub.add_parser("train", help="train and score the study's tasks (resumable), then gather")
    tr.add_argument("--changes", nargs="+", choices=sorted(STUDY), default=list(STUDY))
    tr.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    tr.add_argument("--minutes", type=float, default=BUDGET_MINUTES, help="training time per task [min of one core]")
    tr.add_argument("--quick", action="store_true", help="the small data sets (a smoke run)")
    tr.add_argument("--max-minutes", type=float, default=None,
                    help="stop every training cleanly after this long (wall time; a rerun resumes)")
    tr.add_argument("--root", type=Path, default=None, help="default: data/sweeps/recipes")
    tr.add_argument("--address", default=None, help="a Dask scheduler (default: a LocalCluster)")
    tr.add_argument("--workers", type=int, default=None)
    cl = sub.add_parser("claims", help="chapters 03-04's control claims for each seed's run of a set-up "
                                        "(results/seed_claims.json)")
    cl.add_argument("--change", choices=sorted(c for c in STUDY if c != "two_stage"), required=True)
    cl.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    cl.add_argument("--runs", nargs="+", default=None,
                    help="run folders of data/checkpoints, one per seed (default: pendulum_<change>_s<seed>)")
    cl.add_argument("--trials", type=int, default=10)
    cl.add_argument("--quick", action="store_true")
    cl.add_argument("--workers", type=int, default=None)
    cv = sub.add_parser("converge", help="train a set-up by the convergence rule on validation data, one Dask task "
                                          "per seed (data/checkpoints/pendulum_<change>_s<seed>, resumable)")
    cv.add_argument("--change", choices=sorted(c for c in STUDY if c != "two_stage"), required=True)
    cv.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    cv.add_argument("--max-minutes", type=float, required=True, help="wall time per seed; a rerun resumes")
    cv.add_argument("--limit", type=int, default=CONVERGE_LIMIT,
                    help="the most epochs the rule may ask for (e.g. 3000, the committed `paper` run's length)")
    cv.add_argument("--workers", type=int, default=None)
    lo = sub.add_parser("long", help="score the recipe and the study's two strongest changes at one epoch of their "
                                      "runs (results/recipes_long.json; train them first with converge --limit 1000)")
    lo.add_argument("--changes", nargs="+", choices=sorted(c for c in STUDY if c != "two_stage"),
                    default=list(LONG_CHANGES))
    lo.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    lo.add_argument("--epoch", type=int, default=LONG_EPOCH)
    lo.add_argument("--trials", type=int, default=CONTROL_TRIALS)
    lo.add_argument("--address", default=None, help="a Dask scheduler (default: a LocalCluster)")
    lo.add_argument("--workers", type=int, default=None)
    ga = sub.add_parser("gather", help="write results/recipes.json from the finished tasks")
    ga.add_argument("--minutes", type=float, default=BUDGET_MINUTES)
    ga.add_argument("--root", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.what == "claims":
        from rolnn.systems.pendulum.training import recipe_run

        if args.trials < 1:
            ap.error("--trials must be positive")
        runs = args.runs or [recipe_run(args.change, s) for s in args.seeds]
        if len(runs) != len(args.seeds):
            ap.error(f"--runs names {len(runs)} runs for {len(args.seeds)} seeds")
        out = seed_claims(dict(zip(args.seeds, runs, strict=True)), args.trials, args.quick, n_workers=args.workers)
        out["change"] = args.change
        path = results_dir(args.quick) / "seed_claims.json"
        out = merge_claims(json.loads(path.read_text()) if path.is_file() else None, out)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(out, indent=2))
        os.replace(tmp, path)
        for row in seed_claims_rows(out):
            print(f"{row['claim']}: holds on {row['holds']} of {row['of']}")
        for name, err in out["failures"].items():
            print(f"FAILED {name}: {err}")
        return 1 if out["failures"] else 0
    if args.what == "long":
        if args.trials < 1 or args.epoch < 1:
            ap.error("--trials and --epoch must be positive")
        path = results_dir() / "recipes_long.json"
        old = json.loads(path.read_text()) if path.is_file() else None  # its scores are reused where they fit
        out = long_study(tuple(args.changes), tuple(args.seeds), args.epoch, args.trials, old, args.address,
                         args.workers)
        now = json.loads(path.read_text()) if path.is_file() else None  # another run may have written meanwhile
        out = merge_long(now, out)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(out, indent=2))
        os.replace(tmp, path)
        rows = study_rows(out)
        if "recipe" in rows:
            print(f"adopted by the rule at epoch {args.epoch}: {adopted_change(rows)}")
        for name, err in out["failures"].items():
            print(f"FAILED {name}: {err}")
        return 1 if out["failures"] else 0
    if args.what == "converge":
        if not args.max_minutes > 0:
            ap.error("--max-minutes must be positive")
        if args.limit < CONVERGE_START:
            ap.error(f"--limit must be at least the rule's first check, epoch {CONVERGE_START}")
        change, minutes, limit = args.change, args.max_minutes, args.limit

        def converge_task(task: SweepTask, root: str) -> dict:
            import torch

            torch.set_num_threads(1)
            return converge(change, task.seed, minutes, limit=limit)

        converge_task.__name__ = "converge"
        out = run_sweep([SweepTask(f"{change}_s{s}", seed=s) for s in args.seeds], ".", n_workers=args.workers,
                        fn=converge_task)
        for _, r in sorted(out["results"].items()):
            state = "finished" if r["finished"] else f"stopped for time before epoch {r['epoch_target']}"
            print(f"{r['run']}: {state}" + (f" at epoch {r['epoch']}" if r["finished"] else ""))
        for name, err in out["failures"].items():
            print(f"FAILED {name}: {err}")
        return 1 if out["failures"] else 0
    root = args.root or project_root() / "data" / "sweeps" / "recipes"
    failures: dict[str, str] = {}
    if args.what == "train":
        tasks, after = study_tasks(root, tuple(args.changes), tuple(args.seeds), args.minutes, args.quick)
        group_fn = run_study_group
        if args.max_minutes is not None:
            if not args.max_minutes > 0:
                ap.error("--max-minutes must be positive")
            group_fn = functools.partial(run_study_group, max_seconds=60.0 * args.max_minutes)
        out = run_sweep(tasks, root, address=args.address, n_workers=args.workers, ensemble=1, after=after,
                        group_fn=group_fn)
        failures = out["failures"]
        for name, err in failures.items():
            print(f"FAILED {name}: {err}")
    summary = gather(root, args.minutes)
    summary["failures"] = failures
    path = results_dir() / "recipes.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    os.replace(tmp, path)
    print(f"{len(summary['results'])} finished tasks -> {path}")
    return 1 if failures else 0



# ----------------------------------------------------------------------------- reading the study
PREDICTION_HORIZONS = ("0.1", "0.5", "1")
"""The open-loop prediction horizons [s] of a task's result (``final_prediction_joint_angles_rad``)."""


ADOPTION_RULE = {"angle_margin_deg": 1.0}
"""How the study picks the recipe to adopt (validation only): among the changes that beat the recipe on every
seed (their worst seed's gravity-acceleration error M^-1 g below the recipe's best seed's: a separation the seed
spread cannot explain) and whose median residual angle is at most ``angle_margin_deg`` above the recipe's, the one
with the lowest median error; the recipe itself where no change qualifies."""


def adopted_change(rows: dict[str, dict]) -> str:
    """:data:`ADOPTION_RULE` applied to :func:`study_rows`."""
    if "recipe" not in rows:
        raise ValueError("the study has no finished recipe task to compare the changes with")
    base = rows["recipe"]["metrics"]
    limit = base["angle_deg"]["median"] + ADOPTION_RULE["angle_margin_deg"]
    fits = [c for c, r in rows.items() if c != "recipe" and r["metrics"]["angle_deg"]["median"] <= limit
            and r["metrics"]["gravity_acceleration_error"]["max"] < base["gravity_acceleration_error"]["min"]]
    return min(fits, key=lambda c: rows[c]["metrics"]["gravity_acceleration_error"]["median"], default="recipe")


LONG_EPOCH = 750
"""The epoch of the longer comparison (:func:`score_run_at`): 19.6 min of one core at the calibrated
:data:`SECONDS_PER_EPOCH` (batch 128, H = 10), 3.3x the study's budget, on three seeds of each set-up (a snapshot of
every run is kept every 250 epochs, so ``--epoch 1000`` compares the same runs later, once they have trained there;
the committed `paper` run's gravity-acceleration error starts to fall between 500 and 1000 epochs)."""


LONG_CHANGES = ("recipe", "lnn_lr_x10", "ae_lr_5e-2")
"""The set-ups of the longer comparison: the recipe and the two changes that moved the 6-min study most
(``lnn_lr_x10``: the lowest median gravity error; ``ae_lr_5e-2``: the residual angle 13 deg against the recipe's
31), all at the recipe's time per epoch, so equal epochs are equal training time."""


def long_run(change: str, seed: int) -> str:
    """The run of data/checkpoints/ that holds set-up ``change`` and ``seed`` at :data:`LONG_EPOCH`: the committed
    `paper` run for the recipe's seed 0 (the recipe *is* its settings), else ``pendulum_<change>_s<seed>`` (trained
    on from the study's task by ``converge``)."""
    from rolnn.systems.pendulum.training import recipe_run

    if change not in STUDY or change == "two_stage":
        raise ValueError(f"unknown set-up {change!r} for the longer comparison; one of "
                         f"{', '.join(c for c in STUDY if c != 'two_stage')}")
    return "pendulum" if change == "recipe" and seed == 0 else recipe_run(change, seed)


def score_run_at(change: str, seed: int, epoch: int = LONG_EPOCH, n_trials: int = CONTROL_TRIALS,
                 quick: bool = False) -> dict:
    """The study's scores (validation only, as :func:`run_study_group` computes them: ``sweep.score_models`` and
    the control headline on the problems of ``config.VALIDATION_CONTROL_SEED``) of set-up ``change`` and ``seed``
    at snapshot ``epoch`` of its run (:func:`long_run`), in the format of a study task's result, so that
    :func:`study_rows` and :func:`adopted_change` read it. ``model_sha256``: the snapshot scored."""
    import torch

    from rolnn.core.checkpoints import checkpoint_dir, sha256_file
    from rolnn.core.model import ROLNN
    from rolnn.systems.pendulum.config import VALIDATION_CONTROL_SEED, PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.experiments import control_headline
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup
    from rolnn.systems.pendulum.sweep import score_models

    run = long_run(change, seed)
    folder = checkpoint_dir() / run
    snap = folder / f"epoch_{epoch:04d}.pt"
    diverged = folder / "diverged.json"
    if not snap.is_file() and diverged.is_file() and json.loads(diverged.read_text())["epoch"] <= epoch:
        raise FloatingPointError(f"diverged: {json.loads(diverged.read_text())['message']}")
    if not snap.is_file():
        raise FileNotFoundError(
            f"{snap} does not exist: train the run to epoch {epoch} first (python -m rolnn.systems.pendulum.recipes "
            f"converge --change {change} --seeds {seed} --limit {max(epoch, CONVERGE_START)} --max-minutes 40)")
    manifest = checkpoint_dir() / "MANIFEST.json"
    log = [e for e in json.loads((folder / "log.json").read_text())["epochs"] if int(e["epoch"]) <= epoch]
    if int(log[-1]["epoch"]) != epoch:
        raise RuntimeError(f"{run}/log.json does not reach epoch {epoch} (last {log[-1]['epoch']}): the run is "
                           "not the one its snapshot came from")
    snapshots = [p for p in folder.glob("epoch_*.pt") if int(p.stem.split("_")[1]) <= epoch]
    scale = pendulum_scale(quick)
    params = PendulumParams()
    scores = score_models(snap, snapshots, manifest, params, scale.validation_set, 500, seed)
    model = ROLNN.load(snap, manifest=manifest, dtype=torch.float64)
    ds = generate_dataset(scale.train_set, params, progress=False, workers=1)
    control = control_headline(PendulumSetup.of(AugmentedPendulum(params), model, scale, train=ds), n_trials=n_trials,
                               seed=VALIDATION_CONTROL_SEED)
    return {"task": {"name": f"{change}_s{seed}", "seed": seed, "settings": STUDY[change][0]}, "run": run,
            "epochs": epoch, "model_sha256": sha256_file(snap), "n_trials": n_trials, "split": "validation",
            "training_seconds": float(sum(float(e["seconds"]) for e in log)),
            "loss_by_epoch": [float(e["total"]) for e in log], **scores, "control": control}


def long_study(changes: tuple[str, ...] = LONG_CHANGES, seeds: tuple[int, ...] = SEEDS, epoch: int = LONG_EPOCH,
               n_trials: int = CONTROL_TRIALS, old: dict | None = None, address: str | None = None,
               n_workers: int | None = None) -> dict:
    """The longer comparison at ``epoch`` (``results/recipes_long.json``): :func:`score_run_at` of every set-up and
    seed, one Dask task each (a result of ``old`` is reused while its snapshot's sha256, epoch and trials match),
    in the format of :func:`gather` with the budget of ``epoch`` epochs, and the failures."""
    from rolnn.core.checkpoints import checkpoint_dir, sha256_file
    from rolnn.systems.pendulum.config import VALIDATION_CONTROL_SEED, VALIDATION_SET

    minutes = epoch * SECONDS_PER_EPOCH[(128, 10)] / 60
    results = {}
    todo = []
    for change in changes:
        for seed in seeds:
            name = f"{change}_s{seed}"
            prev = (old or {}).get("results", {}).get(name)
            snap = checkpoint_dir() / long_run(change, seed) / f"epoch_{epoch:04d}.pt"
            if (prev and prev.get("epochs") == epoch and prev.get("n_trials") == n_trials and snap.is_file()
                    and prev.get("model_sha256") == sha256_file(snap)):
                results[name] = prev
            else:
                todo.append(SweepTask(name, seed=seed, settings={"change": change}))
    failures: dict[str, str] = {}
    if todo:
        def score_task(task: SweepTask, root: str) -> dict:
            import torch

            torch.set_num_threads(1)
            return score_run_at(task.settings["change"], task.seed, epoch, n_trials)

        score_task.__name__ = "score"
        out = run_sweep(todo, ".", address=address, n_workers=n_workers, fn=score_task)
        results.update(out["results"])
        failures = out["failures"]
    order = [f"{c}_s{s}" for c in changes for s in seeds]
    diverged = {n: e for n, e in failures.items() if "diverged:" in e}
    return {"budget_minutes": minutes, "epoch": epoch, "diverged": diverged,
            "seconds_per_epoch": {f"{b}x{h}": v for (b, h), v in SECONDS_PER_EPOCH.items()},
            "epochs": {c: epoch for c in changes}, "first_stage_epoch": 0, "seeds": list(seeds),
            "control_trials": n_trials, "validation_control_seed": VALIDATION_CONTROL_SEED,
            "validation_set": VALIDATION_SET.to_dict(), "recipe": RECIPE,
            "changes": {k: {"settings": STUDY[k][0], "what": STUDY[k][1]} for k in changes},
            "runs": {n: results[n]["run"] for n in order if n in results},
            "results": {n: results[n] for n in order if n in results}, "failures": failures}


def merge_long(old: dict | None, new: dict) -> dict:
    """``new`` (:func:`long_study`) with the set-ups and seeds of ``old`` at the same epoch and trials that ``new``
    did not score (scoring one set-up keeps the others'); set-ups in :data:`STUDY` order, seeds sorted."""
    if not old or old.get("epoch") != new["epoch"] or old.get("control_trials") != new["control_trials"]:
        return new
    results = {**{n: r for n, r in old["results"].items() if n not in new["results"]}, **new["results"]}
    changes = [c for c in STUDY if c in old["changes"] or c in new["changes"]]
    seeds = sorted({*old["seeds"], *new["seeds"]})
    order = [f"{c}_s{s}" for c in changes for s in seeds if f"{c}_s{s}" in results]
    failures = {**{n: e for n, e in old.get("failures", {}).items() if n not in results}, **new["failures"]}
    diverged = {n: e for n, e in failures.items() if "diverged:" in e}
    return {**new, "diverged": diverged, "seeds": seeds, "epochs": {c: new["epoch"] for c in changes},
            "changes": {c: {"settings": STUDY[c][0], "what": STUDY[c][1]} for c in changes},
            "runs": {n: results[n]["run"] for n in order}, "results": {n: results[n] for n in order},
            "failures": failures}


def long_adopted(long: dict, rows: dict[str, dict]) -> str:
    """:func:`adopted_change` on the longer comparison, where a set-up with a seed that diverged or failed to be
    scored cannot be adopted (the rule needs every seed to beat the recipe)."""
    bad = {n.rsplit("_s", 1)[0] for n in long.get("failures", {})}
    return adopted_change({c: r for c, r in rows.items() if c == "recipe" or c not in bad})


def seed_claims_task(task: SweepTask, root: str) -> dict:
    """:func:`experiments.control_claims` of the committed run ``task.name`` (its best snapshot) on the chapters'
    test problems (seed 0, ``task.n_control_trials`` problems; quick data with ``task.quick_data``): one Dask task
    of :func:`seed_claims`."""
    import torch

    from rolnn.core.checkpoints import best_snapshot
    from rolnn.core.model import load_pretrained
    from rolnn.systems.pendulum.config import pendulum_params, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.experiments import control_claims
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    torch.set_num_threads(1)
    best, epoch = best_snapshot(task.name)
    scale = pendulum_scale(task.quick_data)
    train = generate_dataset(scale.train_set, pendulum_params("paper"), progress=False, workers=1)
    setup = PendulumSetup.of(AugmentedPendulum(pendulum_params("paper")), load_pretrained(task.name, best), scale,
                             snapshot=best, epoch=epoch, train=train)
    out = control_claims(setup, n_trials=task.n_control_trials, seed=0)
    try:  # a failure here keeps the control claims above
        verdict = validation_verdict(task.name, n_states=50 if task.quick_data else 200)
    except (ValueError, FloatingPointError) as exc:
        verdict = {"error": f"{type(exc).__name__}: {str(exc)[:300]}"}
    out["control_seed"] = out.pop("seed")  # the chapters' test problems; "seed" is the training seed
    from rolnn.core.checkpoints import checkpoint_dir, sha256_file

    sha = sha256_file(checkpoint_dir() / task.name / f"{best}.pt")  # what the claims page checks it against
    return {"run": task.name, "model": best, "epoch": epoch, "model_sha256": sha, **out, "seed": task.seed,
            "validation": verdict}


def seed_claims(runs: dict[int, str], n_trials: int = 10, quick: bool = False, address: str | None = None,
                n_workers: int | None = None) -> dict:
    """The control claims of chapters 03 and 04 for each training seed's run (seed -> folder of data/checkpoints),
    one Dask task per seed; per claim, on how many seeds it holds (``results/seed_claims.json``)."""
    tasks = [SweepTask(run, seed=seed, n_control_trials=n_trials, quick_data=quick) for seed, run in runs.items()]
    out = run_sweep(tasks, ".", address=address, n_workers=n_workers, fn=seed_claims_task)
    per_seed = {int(r["seed"]): r for r in out["results"].values()}
    return claims_summary(per_seed, n_trials, quick, out["failures"])


def claims_summary(per_seed: dict[int, dict], n_trials: int, quick: bool, failures: dict | None = None) -> dict:
    """The record of :func:`seed_claims` from each seed's result: per claim, on how many seeds it holds."""
    names = [c["claim"] for c in next(iter(per_seed.values()))["claims"]] if per_seed else []
    holds = {name: sum(bool(next(c for c in r["claims"] if c["claim"] == name)["reproduced"])
                       for r in per_seed.values()) for name in names}
    return {"quick": quick, "n_trials": n_trials, "runs": {str(k): v for k, v in sorted(per_seed.items())},
            "holds": holds, "n_seeds": len(per_seed), "failures": failures or {}}


def merge_claims(old: dict | None, new: dict) -> dict:
    """``new`` with the seeds of ``old`` it did not recompute (same set-up, trials and scale; else ``new`` alone):
    a rerun of one seed keeps the others."""
    if not old or any(old.get(k) != new.get(k) for k in ("change", "n_trials", "quick")):
        return new
    per_seed = {int(s): r for s, r in old["runs"].items()}
    per_seed.update({int(s): r for s, r in new["runs"].items()})
    return {**claims_summary(per_seed, new["n_trials"], new["quick"], new["failures"]), "change": new["change"]}


def validation_verdict(run: str, n_states: int = 200, seed: int = 0) -> dict:
    """The convergence rule (``learning.CONVERGENCE_RULE``) of the committed run ``run`` measured on the
    validation set (``config.VALIDATION_SET``): the residual angle and the latent dynamics of every snapshot at
    ``n_states`` validation samples, with the run's loss log. Returns the rule's verdict with the per-snapshot
    medians it read."""
    from rolnn.core.checkpoints import best_snapshot, checkpoint_dir
    from rolnn.systems.pendulum import learning as lr
    from rolnn.systems.pendulum.config import VALIDATION_SET, pendulum_params
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

    system = AugmentedPendulum(pendulum_params("paper"))
    val = generate_dataset(VALIDATION_SET, pendulum_params("paper"), progress=False, workers=1)
    best, reached = best_snapshot(run)
    log = json.loads((checkpoint_dir() / run / "log.json").read_text())["epochs"]
    q, qd = lr.angle_sample(val, n_states, seed)
    residual = {e: s["median_deg"] for e, s in
                lr.residual_statistics(lr.angles_by_epoch(run, best, reached, system, q, qd)).items()}
    dyn = lr.dynamics_by_epoch(run, best, reached, system, val, n_states, seed)
    return {**lr.convergence_verdict(log, residual, dyn), "residual_deg": {str(e): v for e, v in residual.items()},
            "gravity_acceleration_error": {str(e): d["gravity_acceleration_error"] for e, d in dyn.items()}}


CONVERGE_START, CONVERGE_STEP, CONVERGE_LIMIT = 1000, 500, 6000
"""Training a set-up by the rule (:func:`converge`): first to this many epochs, then on in steps of this many
while the rule asks, at most to the limit."""


def converge(change: str, seed: int, max_minutes: float, start: int = CONVERGE_START, step: int = CONVERGE_STEP,
             limit: int = CONVERGE_LIMIT, progress: bool = False) -> dict:
    """Train the `paper` pendulum with the set-up ``change`` and ``seed`` (``training.recipe_settings``, from its
    recipe-study task where the run does not exist yet) by the convergence rule on validation data: to ``start``
    epochs, then on by ``step`` while :func:`validation_verdict` asks, up to ``limit``, within ``max_minutes``
    (a later call resumes). Each verdict is appended to ``<run>/convergence.json``. Returns the last verdict with
    ``finished`` (the rule stopped or the limit was reached) and the run's name."""
    import time

    from rolnn.core.checkpoints import checkpoint_dir, record_in_manifest
    from rolnn.systems.pendulum.training import adopt_study_task, recipe_run, recipe_settings, train_pendulum

    run = recipe_run(change, seed)
    out = checkpoint_dir() / run
    adopt_study_task(change, seed, out_dir=out)
    history_path = out / "convergence.json"
    history = json.loads(history_path.read_text()) if history_path.is_file() else []
    if history and (not history[-1]["continue"] or history[-1]["epoch"] >= limit):
        return {"run": run, "finished": True, **history[-1]}
    target = min(limit, max([start, *[h["epoch"] + step for h in history if h["continue"]]]))
    t_end = time.monotonic() + 60.0 * max_minutes
    while True:
        left = t_end - time.monotonic()
        if left <= 0:
            return {"run": run, "finished": False, "epoch_target": target, "stopped": "time"}
        _, log = train_pendulum(out, recipe_settings(change, seed, target), max_seconds=left, progress=progress)
        if log[-1]["epoch"] < target:
            return {"run": run, "finished": False, "epoch_target": target, "stopped": "time"}
        v = validation_verdict(run, seed=seed)
        history = [h for h in history if h["epoch"] != v["epoch"]] + [v]
        tmp = history_path.with_name("convergence.json.tmp")
        tmp.write_text(json.dumps(history, indent=2))
        os.replace(tmp, history_path)
        record_in_manifest(history_path, out.parent / "MANIFEST.json")
        if not v["continue"] or target >= limit:
            return {"run": run, "finished": True, **v}
        target = min(limit, target + step)


if __name__ == "__main__":
    raise SystemExit(main())
