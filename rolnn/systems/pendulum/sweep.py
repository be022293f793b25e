"""Sweeps and multi-seed trainings through Dask (DESIGN section 9): when does the RO-LNN learn M-orthogonal fibres?

Each :class:`~rolnn.systems.pendulum.sweep_tasks.SweepTask` is one independent, resumable training: it writes its own
folder (checkpoints, log, a manifest) and, when done, ``result.json`` keyed by a hash of the task; a rerun skips tasks
whose result matches and resumes unfinished ones from their last checkpoint. :func:`run_sweep` groups the tasks that can
share an optimiser step and submits the groups through the generic runner (:mod:`rolnn.runner`: a ``LocalCluster`` of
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
from pathlib import Path

from rolnn.paths import read_json
from rolnn.runner import Unit, run_each, run_units, single_threaded
from rolnn.systems.pendulum.sweep_scores import evaluate_task, exact_angles, run_control
from rolnn.systems.pendulum.sweep_tasks import (
    CHANGES,
    COUPLINGS,
    ENSEMBLE_MAX,
    RECIPE,
    SweepTask,
    finished_result,
    group_tasks,
    name_parts,
    prepare_task,
    sweep_tasks,
)


def run_group(tasks: list[SweepTask], root: str | Path, max_seconds: float | None = None) -> dict[str, dict | str]:
    """Train (or resume, or skip) tasks that can share an optimiser step
    (:func:`~rolnn.systems.pendulum.sweep_tasks.ensemble_key`) together, as one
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
        done = finished_result(task, root)
        if done is not None:
            out[task.name] = done
            continue
        try:
            todo.append((task, *prepare_task(task, root)))
        except Exception as exc:  # noqa: BLE001 - every failure is reported with its task
            out[task.name] = f"{type(exc).__name__}: {exc}"
    if todo:
        trained = train_ensemble([spec for *_, spec in todo], progress=False, max_seconds=max_seconds)
        for (task, params, ds, s, _), res in zip(todo, trained, strict=True):
            if res.error is not None:
                out[task.name] = f"FloatingPointError: {res.error}"
                continue
            try:
                out[task.name] = evaluate_task(task, root, params, ds, s, res.log, t0)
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


def run_sweep(tasks: list[SweepTask], root: str | Path, address: str | None = None,
              n_workers: int | None = None, fn: object = None, ensemble: int | None = None,
              after: dict[str, str] | None = None, group_fn: object = None) -> dict:
    """Run ``tasks`` as Dask tasks (a LocalCluster with ``n_workers`` single-threaded worker processes, default one
    per core, or the scheduler at ``address``): ``fn(task, root)`` each, e.g.
    :func:`~rolnn.systems.pendulum.sweep_scores.run_control`, or by default the training: tasks that can share an
    optimiser step in groups of up to ``ensemble`` (:func:`~rolnn.systems.pendulum.sweep_tasks.group_tasks`), each group
    one Dask task (``group_fn``, default :func:`run_group`). ``ensemble=None``: on a local cluster, as many per group as
    fill the workers once, at most :data:`~rolnn.systems.pendulum.sweep_tasks.ENSEMBLE_MAX`; with ``address``, 1 (the
    cluster's size is not known here). ``after``: task name -> the name of an earlier task whose group must finish first
    (e.g. a task that starts from another's snapshot). Returns ``{"results": {name: result}, "failures": {name:
    error}}``; every task appears in exactly one."""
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


def task_rows(summary: dict, change: str | None = None, seeds: tuple[int, ...] = (0,), finetuned: bool = False
              ) -> list[dict]:
    """The finished tasks of ``results/orthogonality.json`` (``summary``) of the recipe (``change=None``) or of a
    training change, for ``seeds``, sorted by coupling then seed: one flat row each (coupling, seed, epochs, the
    exact and learned median residual angles [deg] with quartiles, the angle per snapshot, the RO-LNN / PD
    regulation ratio, the lift floor, the test reconstruction RMSE, training minutes, the task's settings, the
    control headline of :func:`~rolnn.systems.pendulum.sweep_scores.run_control` where computed (else None) and
    ``compute_epochs``: its epochs in recipe epochs of equal compute, epochs x H / 10, the same windows per epoch).
    ``finetuned``: the tasks that start from a committed model (``ft_...``) instead."""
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
    ``control.json`` under ``"control"`` where :func:`~rolnn.systems.pendulum.sweep_scores.run_control` wrote one), by
    task name."""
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
