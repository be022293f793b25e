"""Issue 30's recipe study: the tasks at equal training time on validation data, the Dask ordering of a task that
starts from another's snapshot, and the reading of the study (rows over seeds, the adoption rule, the table)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from rolnn.paths import project_root
from rolnn.systems.pendulum import recipes_long, recipes_report, recipes_study
from rolnn.systems.pendulum.sweep import run_sweep
from rolnn.systems.pendulum.sweep_tasks import SweepTask


def test_study_tasks_have_equal_time_validation_scoring_and_the_two_stage_dependency(tmp_path):
    tasks, after = recipes_study.study_tasks(tmp_path, seeds=(0, 1), minutes=6.0)
    names = {t.name for t in tasks}
    assert names == {f"{c}_s{s}" for c in recipes_study.STUDY for s in (0, 1)}
    assert all(t.split == "validation" and t.coupling == 0.0 and t.n_control_trials == 0 for t in tasks)
    by = {t.name: t for t in tasks}
    spe = recipes_study.SECONDS_PER_EPOCH
    for change in ("recipe", "w0", "lnn_lr_x3", "lnn_lr_x10", "batch_32", "ae_lr_5e-2"):
        s = by[f"{change}_s0"].settings
        seconds = s["epochs"] * spe[(s["batch_size"], 10)]
        assert seconds == pytest.approx(360.0, rel=0.03)  # equal training time, whatever the batch
        assert s["snapshots"][0] == 0 and s["snapshots"][-1] == s["epochs"]
        assert by[f"{change}_s1"].seed == 1 and by[f"{change}_s1"].settings == s
    assert by["recipe_s0"].settings == {**recipes_study.RECIPE, "epochs": 228, "snapshots": (0, 57, 114, 171, 228)}
    assert by["lnn_lr_x10_s0"].settings["lr_lnn"] == pytest.approx(10 * 7e-4)
    assert by["batch_32_s0"].settings["batch_size"] == 32 and "lr_ae" not in by["batch_32_s0"].settings
    # two stages: the recipe's snapshot at half the time, then H = 50 with the AE frozen for the other half
    half = recipes_study.first_stage_epoch(6.0)
    assert half in by["recipe_s0"].settings["snapshots"]
    two = by["two_stage_s1"]
    assert Path(two.init).name == f"epoch_{half:04d}.pt" and Path(two.init).parent.name == "recipe_s1"
    assert two.settings["horizon"] == 50 and two.settings["freeze_ae"]
    stage_two = two.settings["epochs"] * spe[(128, 50)]
    assert stage_two + half * spe[(128, 10)] == pytest.approx(360.0, rel=0.03)
    assert after == {"two_stage_s0": "recipe_s0", "two_stage_s1": "recipe_s1"}
    # the two-stage change alone brings its first stage
    alone, _ = recipes_study.study_tasks(tmp_path, changes=("two_stage",), seeds=(0,))
    assert [t.name for t in alone] == ["recipe_s0", "two_stage_s0"]
    with pytest.raises(ValueError, match="unknown change"):
        recipes_study.study_epochs("nope")
    with pytest.raises(ValueError, match="minutes"):
        recipes_study.study_epochs("recipe", 0.0)


def test_a_task_init_inside_the_project_is_recorded_relative_to_it():
    tasks, _ = recipes_study.study_tasks(project_root() / "data" / "sweeps" / "recipes", changes=("two_stage",),
                                         seeds=(0,))
    assert tasks[1].init.startswith("data/sweeps/recipes/recipe_s0/")  # the task key holds no machine path


def test_split_enters_the_task_key_only_where_it_is_not_the_default():
    plain = SweepTask("a", settings={"epochs": 3})
    assert plain.key() == SweepTask("a", settings={"epochs": 3}, split="test").key()
    assert plain.key() != SweepTask("a", settings={"epochs": 3}, split="validation").key()
    with pytest.raises(ValueError, match="split"):
        SweepTask("a", split="train")
    # the committed sweep results written before the field existed are still recognised as finished (those
    # written before the ``init`` field, which changed every key then, already were not)
    done = [json.loads(f.read_text()) for f in (project_root() / "data" / "sweeps" / "coupling").glob("*/result.json")]
    current = [r for r in done if "init" in r["task"]]
    assert len(current) >= 10 and all(SweepTask(**r["task"]).key() == r["task_key"] for r in current)


def test_run_sweep_refuses_an_order_it_cannot_keep(tmp_path):
    tasks = [SweepTask("a"), SweepTask("b")]
    with pytest.raises(ValueError, match="earlier"):
        run_sweep(tasks, tmp_path, after={"a": "b"})
    with pytest.raises(ValueError, match="must be tasks"):
        run_sweep(tasks, tmp_path, after={"b": "missing"})


@pytest.mark.slow
def test_run_sweep_starts_a_dependent_task_after_its_first(tmp_path):
    def stamp_group(tasks: list[SweepTask], root: str) -> dict:
        """A stand-in for training (defined here, so that Dask ships it by value): start and end times."""
        out = {}
        for t in tasks:
            start = time.time()
            time.sleep(1.5 if t.name == "first" else 0.0)
            out[t.name] = {"start": start, "end": time.time()}
        return out

    tasks = [SweepTask("first"), SweepTask("other"), SweepTask("second")]
    out = run_sweep(tasks, tmp_path, n_workers=2, ensemble=1, after={"second": "first"}, group_fn=stamp_group)
    res = out["results"]
    assert not out["failures"] and set(res) == {"first", "other", "second"}
    assert res["second"]["start"] >= res["first"]["end"]


def _fake_result(change: str, seed: int, gravity_error: float, angle: float, seconds: float = 360.0) -> dict:
    dyn = {"gravity_norm_ratio": 0.5, "gravity_cosine": 0.4, "gravity_acceleration_error": gravity_error,
           "acceleration_error": 0.6, "acceleration_error_p90": 2.0}
    return {"task": {"name": f"{change}_s{seed}", "seed": seed,
                     "settings": {**recipes_study.RECIPE, **recipes_study.STUDY[change][0], "epochs": 4}},
            "epochs": 4, "training_seconds": seconds, "learned_residual_deg": {"median": angle},
            "learned_residual_deg_by_epoch": {"0": {"median": 40.0}, "4": {"median": angle}},
            "dynamics_by_epoch": {"0": {**dyn, "gravity_acceleration_error": 1.0}, "4": dyn},
            "final_prediction_joint_angles_rad": {h: {"error": 0.1 * float(h), "motion": 0.3}
                                                  for h in recipes_study.PREDICTION_HORIZONS},
            "control": {"regulation": {"ratio_to_pd": {"paper_gains": 0.8, "designed_gains": 0.9}},
                        "tracking": {"ratio_to_pd": {"paper_gains": 1.1, "designed_gains": 1.2},
                                     "feedforward_error": {"median_relative": 0.7, "nominal_median_relative": 0.2,
                                                           "floor_median_relative": 0.1}}}}


def _fake_study(results: list[dict]) -> dict:
    return {"changes": {k: {} for k in recipes_study.STUDY}, "first_stage_epoch": 114,
            "seconds_per_epoch": {f"{b}x{h}": v for (b, h), v in recipes_study.SECONDS_PER_EPOCH.items()},
            "results": {r["task"]["name"]: r for r in results}}


def test_study_rows_take_the_median_over_seeds_and_the_rule_adopts_the_best_dynamics():
    study = _fake_study([_fake_result("recipe", 0, 0.9, 10.0), _fake_result("recipe", 1, 0.7, 12.0),
                         _fake_result("recipe", 2, 0.8, 11.0),
                         _fake_result("lnn_lr_x10", 0, 0.2, 11.5), _fake_result("lnn_lr_x10", 1, 0.3, 11.8),
                         _fake_result("w0", 0, 0.1, 30.0),  # best dynamics, but its fibres are far worse
                         _fake_result("two_stage", 0, 0.5, 11.0, seconds=180.0)])
    rows = recipes_report.study_rows(study)
    assert list(rows) == ["recipe", "w0", "lnn_lr_x10", "two_stage"]  # STUDY order, finished changes only
    g = rows["recipe"]["metrics"]["gravity_acceleration_error"]
    assert (g["median"], g["min"], g["max"], g["n"]) == pytest.approx((0.8, 0.7, 0.9, 3))
    assert rows["lnn_lr_x10"]["seeds"] == [0, 1]
    assert rows["recipe"]["by_seed"][1]["prediction_0.5"] == pytest.approx(0.05)
    assert rows["recipe"]["metrics"]["regulation_paper_gains"]["median"] == pytest.approx(0.8)
    assert rows["recipe"]["metrics"]["feedforward_error"]["median"] == pytest.approx(0.7)
    # the two-stage time holds its first stage (the recipe's 114 epochs); the budget is the calibrated time
    assert rows["two_stage"]["metrics"]["wall_minutes"]["median"] == pytest.approx(3.0 + 114 * 1.57 / 60)
    assert rows["two_stage"]["metrics"]["minutes"]["median"] == pytest.approx((4 * 5.91 + 114 * 1.57) / 60)
    assert rows["recipe"]["metrics"]["minutes"]["median"] == pytest.approx(4 * 1.57 / 60)
    assert recipes_study.adopted_change(rows) == "lnn_lr_x10"
    # a change that does not beat the recipe on every seed is not adopted: within the seeds' spread
    overlap = recipes_report.study_rows(_fake_study([
        *(_fake_result("recipe", s, e, 10.0) for s, e in enumerate((0.9, 0.5))),
        _fake_result("lnn_lr_x3", 0, 0.4, 10.0), _fake_result("lnn_lr_x3", 1, 0.6, 10.0)]))
    assert recipes_study.adopted_change(overlap) == "recipe"
    assert "adopts **no change**" in recipes_report.study_text({**study, "budget_minutes": 6, "seeds": [0, 1],
                                                         "validation_control_seed": 100}, overlap)
    table = recipes_report.study_table(rows)
    lines = table.splitlines()
    assert len(lines) == 2 + 12 and lines[0].split(" | ")[1:] == [*rows][:-1] + [f"{[*rows][-1]} |"]
    assert lines[2].startswith("| seeds | ") and "80 [70, 90] %" in table
    assert all(line.count("|") == len(rows) + 2 for line in lines)
    curves = recipes_report.study_curves(study)
    assert [m for m, _ in curves["recipe"][0]] == pytest.approx([0.0, 4 * 1.57 / 60])
    assert curves["two_stage"][0][0][0] == pytest.approx(114 * 1.57 / 60)  # after its first stage
    assert curves["recipe"][0][-1][1]["angle_deg"] == 10.0
    with pytest.raises(ValueError, match="no finished recipe"):
        recipes_study.adopted_change({k: v for k, v in rows.items() if k != "recipe"})


def test_the_committed_study_has_every_change_and_seed_with_finite_scores():
    path = project_root() / "results" / "recipes.json"
    study = json.loads(path.read_text())
    rows = recipes_report.study_rows(study)
    assert set(rows) == set(recipes_study.STUDY) and all(r["seeds"] == [0, 1, 2] for r in rows.values())
    assert not study["failures"]
    for change, r in rows.items():
        m = r["metrics"]
        budget = study["budget_minutes"]  # equal time: the epochs at the calibrated time per epoch
        assert 0.97 * budget < m["minutes"]["min"] <= m["minutes"]["max"] < 1.03 * budget, change
        assert m["wall_minutes"]["min"] > 0.5 * budget, change  # and the measured time is of that order
        for key in ("angle_deg", "gravity_acceleration_error", "acceleration_error", "feedforward_error"):
            assert np.isfinite(m[key]["median"]) and m[key]["min"] >= 0, (change, key)
        assert -1.0 <= m["gravity_cosine"]["min"] <= m["gravity_cosine"]["max"] <= 1.0
    for r in study["results"].values():
        assert r["split"] == "validation" and r["control"]["seed"] == study["validation_control_seed"]
    assert recipes_study.adopted_change(rows) in recipes_study.STUDY


def test_a_recipe_run_has_the_settings_of_its_study_task_except_what_a_resume_may_change(tmp_path):
    from rolnn.core.training import RESUMABLE_CHANGES
    from rolnn.systems.pendulum.sweep_tasks import settings_of
    from rolnn.systems.pendulum.training import recipe_run, recipe_settings

    tasks, _ = recipes_study.study_tasks(tmp_path, seeds=(2,))
    for task in tasks:
        change = task.name.rsplit("_s", 1)[0]
        if change == "two_stage":
            with pytest.raises(ValueError, match="two_stage"):
                recipe_settings(change, 2)
            continue
        run = recipe_settings(change, 2, epochs=3000).to_dict()
        study = settings_of(task).to_dict()
        assert {k: v for k, v in run.items() if k not in RESUMABLE_CHANGES} == \
               {k: v for k, v in study.items() if k not in RESUMABLE_CHANGES}, change
        assert run["epochs"] == 3000 and {0, 10, 100, 250, 2750, 3000} <= set(run["snapshots"])
    assert recipe_run("lnn_lr_x10", 1) == "pendulum_lnn_lr_x10_s1"
    with pytest.raises(ValueError, match="unknown recipe"):
        recipe_settings("nope")


def test_adopting_a_study_task_copies_it_verified_and_the_run_resumes_it(tmp_path):
    import torch

    from rolnn.core.checkpoints import verify_checkpoint
    from rolnn.core.training import TrainSettings, Windows, train
    from rolnn.systems.pendulum.training import adopt_study_task

    gen = torch.Generator().manual_seed(0)
    w = Windows(q=torch.randn(32, 4, 15, generator=gen) * 0.1, qd=torch.randn(32, 4, 15, generator=gen) * 0.1,
                tau=torch.zeros(32, 3, 15))
    s = TrainSettings(n_windows=32, horizon=3, epochs=2, batch_size=16, snapshots=(0, 2), checkpoint_every=1)
    task = tmp_path / "study" / "w0_s1"
    train(w, task, s, resume=False, progress=False, manifest=task / "MANIFEST.json")
    (task / "result.json").write_text("{}")
    out = tmp_path / "checkpoints" / "pendulum_w0_s1"
    assert adopt_study_task("w0", 1, study_root=tmp_path / "study", out_dir=out) == out
    copied = {p.name for p in out.iterdir()}
    assert {"checkpoint.pt", "log.json", "final.pt", "epoch_0000.pt", "epoch_0002.json"} <= copied
    assert "result.json" not in copied and "MANIFEST.json" not in copied  # the study's scores stay with it
    for name in copied:
        verify_checkpoint(out / name, tmp_path / "checkpoints" / "MANIFEST.json")
    _, log = train(w, out, TrainSettings(**{**s.to_dict(), "epochs": 4}), progress=False,
                   manifest=tmp_path / "checkpoints" / "MANIFEST.json")
    assert [e["epoch"] for e in log] == [0, 1, 2, 3, 4]  # resumed at epoch 2, not restarted
    # a second adoption leaves the run alone; a missing task says what to do
    assert adopt_study_task("w0", 1, study_root=tmp_path / "study", out_dir=out) == out
    with pytest.raises(FileNotFoundError, match="recipes train --changes lnn_lr_x3 --seeds 0"):
        adopt_study_task("lnn_lr_x3", 0, study_root=tmp_path / "study", out_dir=tmp_path / "none")


@pytest.mark.slow
def test_control_claims_of_a_model_are_the_chapters_claims():
    """The per-seed claims (issue 30) are computed as chapters 03 and 04 compute theirs: the same claims, in order,
    each decided by its own numbers."""
    from rolnn.core.model import load_pretrained
    from rolnn.systems.pendulum.config import QUICK_SCALE, pendulum_params
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.experiments import control_claims
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    model = load_pretrained("pendulum", "final")
    train = generate_dataset(QUICK_SCALE.train_set, pendulum_params("paper"), progress=False)
    setup = PendulumSetup.of(AugmentedPendulum(pendulum_params("paper")), model, QUICK_SCALE, train=train)
    out = control_claims(setup, n_trials=1, seed=0)
    chapters = [c["claim"] for name in ("regulation", "tracking")
                for c in json.loads((project_root() / "results" / f"{name}.json").read_text())["claims"]]
    assert [c["claim"] for c in out["claims"]] == chapters
    med, avg = out["regulation_final_median"], out["tracking_time_average_median"]
    assert out["claims"][0]["reproduced"] == (med["rolnn"] < med["pd"])
    assert out["claims"][5]["reproduced"] == (avg["rolnn_designed"] < avg["pd"])
    assert out["claims"][6]["reproduced"] == (avg["hybrid"] <= min(avg.values()))
    assert set(avg) == {"rolnn", "hybrid", "pd", "linear_intrusive", "rolnn_designed"}


def test_converge_trains_on_while_the_rule_asks_records_each_verdict_and_resumes(tmp_path, monkeypatch):
    """The control flow of training by the rule, with the training and the verdict stood in for: to the start,
    then on by the step while the rule asks; each verdict in convergence.json; a finished run is not trained again;
    a run out of time says so and a later call resumes at its target."""
    import rolnn.core.checkpoints as ck
    import rolnn.systems.pendulum.training as tr

    monkeypatch.setattr(ck, "checkpoint_dir", lambda: tmp_path)
    monkeypatch.setattr(tr, "adopt_study_task", lambda *a, **k: None)
    trained = []

    def fake_train(out, s, max_seconds=None, progress=False):
        out.mkdir(parents=True, exist_ok=True)
        trained.append(s.epochs)
        return None, [{"epoch": s.epochs}]

    asks = iter([True, True, False])
    monkeypatch.setattr(tr, "train_pendulum", fake_train)
    monkeypatch.setattr(recipes_long, "validation_verdict",
                        lambda run, seed=0: {"epoch": trained[-1], "continue": next(asks)})
    out = recipes_long.converge("lnn_lr_x10", 1, max_minutes=10.0, start=1000, step=500, limit=6000)
    assert trained == [1000, 1500, 2000] and out["finished"] and out["epoch"] == 2000
    history = json.loads((tmp_path / "pendulum_lnn_lr_x10_s1" / "convergence.json").read_text())
    assert [(h["epoch"], h["continue"]) for h in history] == [(1000, True), (1500, True), (2000, False)]
    assert recipes_long.converge("lnn_lr_x10", 1, max_minutes=10.0)["finished"] and trained == [1000, 1500, 2000]
    # out of time: the run stops short of its target; the next call resumes at it
    monkeypatch.setattr(tr, "train_pendulum", lambda out, s, max_seconds=None, progress=False:
                        (out.mkdir(parents=True, exist_ok=True), [{"epoch": s.epochs - 7}]))
    short = recipes_long.converge("w0", 2, max_minutes=1.0, start=1000)
    assert not short["finished"] and short["stopped"] == "time" and short["epoch_target"] == 1000


def test_the_learning_chapter_table_of_the_recipe_over_seeds():
    from rolnn.systems.pendulum.recipes_report import seed_table, seed_text

    def run(seed: int, ok: bool, train_on: bool, tracking: float) -> dict:
        return {"run": "pendulum" if seed == 0 else f"pendulum_recipe_s{seed}", "model": "final", "epoch": 3000,
                "claims": [{"claim": "RO-LNN tracks better than PD", "reproduced": ok, "numbers": "x"}],
                "regulation_final_median": {"rolnn": 0.3, "pd": 0.5},
                "tracking_time_average_median": {"rolnn": tracking, "pd": 0.25, "hybrid": 0.3},
                "validation": {"epoch": 3000, "continue": train_on, "residual_deg": {"3000": 4.42},
                               "gravity_acceleration_error": {"3000": 0.3}}}

    data = {"n_trials": 10, "change": "recipe", "n_seeds": 2, "holds": {"RO-LNN tracks better than PD": 1},
            "runs": {"0": run(0, True, True, 0.2), "1": run(1, False, False, float("inf"))}}
    table = seed_table(data)
    assert "| 0 | `pendulum` | 3000 | 4.4 | 30 | train on | 0.60 | 0.80 | RO-LNN |" in table
    assert "| 1 | `pendulum_recipe_s1` | 3000 | 4.4 | 30 | converged | 0.60 | inf | model-free PD |" in table
    text = seed_text(data)
    assert "train on for seed 0." in text and "RO-LNN tracks better than PD: 1 of 2" in text


def test_a_rerun_of_one_seed_keeps_the_others():
    from rolnn.systems.pendulum.recipes_long import claims_summary, merge_claims

    def run(seed: int, ok: bool) -> dict:
        return {"seed": seed, "claims": [{"claim": "c", "reproduced": ok, "numbers": ""}]}

    old = {**claims_summary({1: run(1, True), 2: run(2, False)}, 10, False), "change": "recipe"}
    new = {**claims_summary({0: run(0, True)}, 10, False), "change": "recipe"}
    merged = merge_claims(old, new)
    assert list(merged["runs"]) == ["0", "1", "2"] and merged["holds"] == {"c": 2} and merged["n_seeds"] == 3
    assert merge_claims({**old, "n_trials": 3}, new) == new  # other trials: nothing kept


def test_the_longer_comparison_reads_the_recipe_seed_0_from_the_committed_run():
    assert recipes_study.long_run("recipe", 0) == "pendulum"
    assert recipes_study.long_run("recipe", 2) == "pendulum_recipe_s2"
    assert recipes_study.long_run("lnn_lr_x10", 0) == "pendulum_lnn_lr_x10_s0"
    with pytest.raises(ValueError, match="unknown set-up"):
        recipes_study.long_run("two_stage", 0)
    with pytest.raises(FileNotFoundError, match="converge --change w0 --seeds 0 --limit 1000"):
        recipes_long.score_run_at("w0", 0, epoch=1000)


def test_a_snapshot_scored_in_the_study_format_reads_as_a_study_task():
    """score_run_at on the committed run's snapshot at epoch 250 (quick validation data, one control problem):
    the study's reader takes it, its snapshots stop at the epoch, and the time is the log's up to it."""
    res = recipes_long.score_run_at("recipe", 0, epoch=250, n_trials=1, quick=True)
    assert res["epochs"] == 250 and res["split"] == "validation" and res["run"] == "pendulum"
    assert sorted(int(e) for e in res["dynamics_by_epoch"]) == [0, 10, 100, 250]
    assert len(res["loss_by_epoch"]) == 251
    study = {"seconds_per_epoch": {f"{b}x{h}": v for (b, h), v in recipes_study.SECONDS_PER_EPOCH.items()},
             "first_stage_epoch": 0, "changes": {"recipe": {}}, "results": {"recipe_s0": res}}
    m = recipes_report.task_metrics(res, study)
    assert m["minutes"] == pytest.approx(250 * recipes_study.SECONDS_PER_EPOCH[(128, 10)] / 60)
    assert m["epochs"] == 250 and np.isfinite(m["angle_deg"]) and np.isfinite(m["gravity_acceleration_error"])
    assert res["control"]["seed"] != 0  # the validation control problems


def test_the_committed_longer_comparison_is_complete_at_one_epoch_on_validation():
    study = json.loads((project_root() / "results" / "recipes_long.json").read_text())
    rows = recipes_report.study_rows(study)
    assert set(rows) == set(recipes_study.LONG_CHANGES) and rows["recipe"]["seeds"] == [0, 1, 2]
    for change, r in rows.items():  # every seed of the comparison scored, or its failure (a divergence) recorded
        failed = {int(n.rsplit("_s", 1)[1]) for n in study["failures"] if n.rsplit("_s", 1)[0] == change}
        assert len(r["seeds"]) >= 1 and not failed & set(r["seeds"]), change
    assert set(study["diverged"]) <= set(study["failures"])
    assert all("diverged:" in e for e in study["failures"].values())  # no other failure left unexplained
    for name, r in study["results"].items():
        assert r["epochs"] == study["epoch"] == recipes_study.LONG_EPOCH and r["split"] == "validation", name
        assert r["control"]["seed"] == study["validation_control_seed"], name
        assert max(int(e) for e in r["dynamics_by_epoch"]) == study["epoch"], name
    for change, r in rows.items():
        m = r["metrics"]
        assert m["minutes"]["min"] == pytest.approx(study["budget_minutes"]), change  # equal epochs, equal time
        for key in ("angle_deg", "gravity_acceleration_error", "acceleration_error"):
            assert np.isfinite(m[key]["max"]) and m[key]["min"] >= 0, (change, key)
    adopted = recipes_study.long_adopted(study, rows)
    assert adopted in recipes_study.LONG_CHANGES and not any(n.startswith(adopted) for n in study["diverged"])
