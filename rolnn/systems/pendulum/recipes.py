"""The recipe study of issue 30: which training recipe makes the latent dynamics of the `paper` pendulum converge?

Every change of :data:`~rolnn.systems.pendulum.recipes_study.STUDY` trains from scratch on the `paper` variant, for
seeds 0 / 1 / 2, at an **equal training time** per task (:data:`~rolnn.systems.pendulum.recipes_study.BUDGET_MINUTES` of
one core, turned into epochs with the per-epoch times of
:data:`~rolnn.systems.pendulum.recipes_study.SECONDS_PER_EPOCH`, measured on the study's machine with two workers side
by side), and is scored on **validation** data only: the residual angle and the latent-dynamics checks
(``rolnn.evaluation.dynamics``) on ``config.VALIDATION_SET`` states, the open-loop joint-angle prediction on its runs,
and RO-LNN / PD regulation and tracking (``experiments.control_headline``) on the validation control problems of
``config.VALIDATION_CONTROL_SEED``. The chapters' test states and problems are never looked at here.

Each task is a :class:`rolnn.systems.pendulum.sweep_tasks.SweepTask` in ``data/sweeps/recipes/<change>_s<seed>/``, run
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

from rolnn.systems.pendulum.recipes_long import (
    CONVERGE_LIMIT,
    CONVERGE_START,
    converge,
    long_study,
    merge_claims,
    merge_long,
    seed_claims,
)
from rolnn.systems.pendulum.recipes_study import (
    BUDGET_MINUTES,
    CONTROL_TRIALS,
    LONG_CHANGES,
    LONG_EPOCH,
    RECIPE,
    SECONDS_PER_EPOCH,
    SEEDS,
    STUDY,
    adopted_change,
    first_stage_epoch,
    study_epochs,
    study_tasks,
)
from rolnn.systems.pendulum.sweep import run_group, run_sweep
from rolnn.systems.pendulum.sweep_scores import run_control
from rolnn.systems.pendulum.sweep_tasks import SweepTask


def run_study_group(tasks: list[SweepTask], root: str | Path, max_seconds: float | None = None) -> dict:
    """Train and score a group (:func:`sweep.run_group`, stopping cleanly after ``max_seconds``), then the
    validation control headline of each finished task (:func:`~rolnn.systems.pendulum.sweep_scores.run_control` on the
    problems of ``config.VALIDATION_CONTROL_SEED``), under ``"control"``."""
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



if __name__ == "__main__":
    raise SystemExit(main())
