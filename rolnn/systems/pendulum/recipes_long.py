"""The recipe study beyond its budget (issue 30): the long runs of the leading changes scored at one epoch on
validation data (:func:`long_study`), the headline claims of a run on every seed (:func:`seed_claims`), and training
a set-up on until its validation verdict settles (:func:`converge`).
"""

from __future__ import annotations

import json
import os

from rolnn.systems.pendulum import recipes_study as rs
from rolnn.systems.pendulum.sweep import run_sweep
from rolnn.systems.pendulum.sweep_tasks import SweepTask


def score_run_at(change: str, seed: int, epoch: int = rs.LONG_EPOCH, n_trials: int = rs.CONTROL_TRIALS,
                 quick: bool = False) -> dict:
    """The study's scores (validation only, as :func:`~rolnn.systems.pendulum.recipes.run_study_group` computes them:
    ``sweep_scores.score_models`` and
    the control headline on the problems of ``config.VALIDATION_CONTROL_SEED``) of set-up ``change`` and ``seed``
    at snapshot ``epoch`` of its run (:func:`~rolnn.systems.pendulum.recipes_study.long_run`), in the format of a study
    task's result, so that
    :func:`~rolnn.systems.pendulum.recipes_report.study_rows` and
    :func:`~rolnn.systems.pendulum.recipes_study.adopted_change` read it. ``model_sha256``: the snapshot scored."""
    import torch

    from rolnn.core.checkpoints import checkpoint_dir, sha256_file
    from rolnn.core.model import ROLNN
    from rolnn.systems.pendulum.config import VALIDATION_CONTROL_SEED, PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.experiments import control_headline
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup
    from rolnn.systems.pendulum.sweep_scores import score_models

    run = rs.long_run(change, seed)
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
    return {"task": {"name": f"{change}_s{seed}", "seed": seed, "settings": rs.STUDY[change][0]}, "run": run,
            "epochs": epoch, "model_sha256": sha256_file(snap), "n_trials": n_trials, "split": "validation",
            "training_seconds": float(sum(float(e["seconds"]) for e in log)),
            "loss_by_epoch": [float(e["total"]) for e in log], **scores, "control": control}


def long_study(changes: tuple[str, ...] = rs.LONG_CHANGES, seeds: tuple[int, ...] = rs.SEEDS,
               epoch: int = rs.LONG_EPOCH, n_trials: int = rs.CONTROL_TRIALS, old: dict | None = None,
               address: str | None = None, n_workers: int | None = None) -> dict:
    """The longer comparison at ``epoch`` (``results/recipes_long.json``): :func:`score_run_at` of every set-up and
    seed, one Dask task each (a result of ``old`` is reused while its snapshot's sha256, epoch and trials match),
    in the format of :func:`~rolnn.systems.pendulum.recipes.gather` with the budget of ``epoch`` epochs, and the
    failures."""
    from rolnn.core.checkpoints import checkpoint_dir, sha256_file
    from rolnn.systems.pendulum.config import VALIDATION_CONTROL_SEED, VALIDATION_SET

    minutes = epoch * rs.SECONDS_PER_EPOCH[(128, 10)] / 60
    results = {}
    todo = []
    for change in changes:
        for seed in seeds:
            name = f"{change}_s{seed}"
            prev = (old or {}).get("results", {}).get(name)
            snap = checkpoint_dir() / rs.long_run(change, seed) / f"epoch_{epoch:04d}.pt"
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
            "seconds_per_epoch": {f"{b}x{h}": v for (b, h), v in rs.SECONDS_PER_EPOCH.items()},
            "epochs": {c: epoch for c in changes}, "first_stage_epoch": 0, "seeds": list(seeds),
            "control_trials": n_trials, "validation_control_seed": VALIDATION_CONTROL_SEED,
            "validation_set": VALIDATION_SET.to_dict(), "recipe": rs.RECIPE,
            "changes": {k: {"settings": rs.STUDY[k][0], "what": rs.STUDY[k][1]} for k in changes},
            "runs": {n: results[n]["run"] for n in order if n in results},
            "results": {n: results[n] for n in order if n in results}, "failures": failures}


def merge_long(old: dict | None, new: dict) -> dict:
    """``new`` (:func:`long_study`) with the set-ups and seeds of ``old`` at the same epoch and trials that ``new``
    did not score (scoring one set-up keeps the others'); set-ups in :data:`~rolnn.systems.pendulum.recipes_study.STUDY`
    order, seeds sorted."""
    if not old or old.get("epoch") != new["epoch"] or old.get("control_trials") != new["control_trials"]:
        return new
    results = {**{n: r for n, r in old["results"].items() if n not in new["results"]}, **new["results"]}
    changes = [c for c in rs.STUDY if c in old["changes"] or c in new["changes"]]
    seeds = sorted({*old["seeds"], *new["seeds"]})
    order = [f"{c}_s{s}" for c in changes for s in seeds if f"{c}_s{s}" in results]
    failures = {**{n: e for n, e in old.get("failures", {}).items() if n not in results}, **new["failures"]}
    diverged = {n: e for n, e in failures.items() if "diverged:" in e}
    return {**new, "diverged": diverged, "seeds": seeds, "epochs": {c: new["epoch"] for c in changes},
            "changes": {c: {"settings": rs.STUDY[c][0], "what": rs.STUDY[c][1]} for c in changes},
            "runs": {n: results[n]["run"] for n in order}, "results": {n: results[n] for n in order},
            "failures": failures}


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


