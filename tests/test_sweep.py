"""DESIGN section 9: the exact Euclidean-vs-M residual angle, and the Dask sweep runner on a toy sweep."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rolnn.systems.pendulum.sweep import run_sweep
from rolnn.systems.pendulum.sweep_scores import exact_angles
from rolnn.systems.pendulum.sweep_tasks import SweepTask


def test_exact_residual_angle_is_zero_at_coupling_0_and_grows_with_it():
    out = exact_angles(couplings=(0.0, 0.05, 0.2, 0.4), quick=True, n_samples=300)["euclidean_residual_deg_by_coupling"]
    medians = [out[str(c)]["median"] for c in (0.0, 0.05, 0.2, 0.4)]
    assert medians[0] < 1e-9  # block-diagonal h: Euclidean and M-orthogonal fibres coincide
    assert np.all(np.diff(medians) > 0) and medians[-1] > 5.0


TOY = {"n_windows": 16, "horizon": 3, "epochs": 2, "batch_size": 8, "checkpoint_every": 1, "snapshots": (0,)}


@pytest.mark.slow
def test_toy_sweep_gathers_every_task_reports_failures_and_resumes(tmp_path):
    model = {"dims": (15, 6, 3), "hidden": (8,)}
    tasks = [SweepTask("a", coupling=0.0, settings={**TOY, "snapshots": (0, 2)}, model=model, quick_data=True,
                       n_angle_samples=50, n_control_trials=1),
             SweepTask("b", coupling=0.4, seed=1, settings=TOY, model=model, quick_data=True, n_angle_samples=50,
                       n_control_trials=0)]
    bad = SweepTask("bad", settings={**TOY, "horizon": 100_000}, model=model, quick_data=True)
    out = run_sweep([*tasks, bad], tmp_path, n_workers=2)
    assert set(out["results"]) == {"a", "b"} and set(out["failures"]) == {"bad"}
    assert "horizon" in out["failures"]["bad"]
    for name in ("a", "b"):
        r = out["results"][name]
        assert r["epochs"] == 2 and not r["skipped"] and np.isfinite(r["final_loss"])
        assert 0.0 <= r["learned_residual_deg"]["median"] <= 90.0
    a = out["results"]["a"]
    assert set(a["learned_residual_deg_by_epoch"]) == {"0", "2"} and len(a["loss_by_epoch"]) == 3
    assert a["learned_residual_deg_by_epoch"]["2"] == a["learned_residual_deg"]  # the last snapshot is the model
    assert set(a["dynamics_by_epoch"]) == {"0", "2"}  # the latent dynamics of every snapshot, and the prediction
    assert all(-1 <= d["gravity_cosine"] <= 1 and d["acceleration_error"] >= 0 for d in a["dynamics_by_epoch"].values())
    assert set(a["final_prediction_joint_angles_rad"]) == {"0.1", "0.5", "1"}
    reg = a["regulation"]
    assert set(reg["final_error_median"]) == {"rolnn", "pd"} and reg["n_trials"] == 1
    assert reg["ratio_to_pd"] == pytest.approx(reg["final_error_median"]["rolnn"] / reg["final_error_median"]["pd"])
    assert 0.0 <= reg["lift_floor_median"] <= 1.0
    assert a["test_reconstruction_rmse"]["q"] > 0 and a["test_reconstruction_rmse"]["qd"] > 0
    assert "regulation" not in out["results"]["b"]
    assert a["trained_with"] == 2 and out["results"]["b"]["trained_with"] == 2  # one ensemble for both
    assert out["results"]["a"]["euclidean_residual_deg"]["median"] < 1e-9
    assert out["results"]["b"]["euclidean_residual_deg"]["median"] > 1.0
    # resume: a finished task is skipped, a task without its result is recomputed (from its checkpoints)
    (tmp_path / "b" / "result.json").unlink()
    again = run_sweep(tasks, tmp_path, n_workers=2)
    assert again["results"]["a"]["skipped"] and not again["results"]["b"]["skipped"]
    assert json.loads((tmp_path / "b" / "result.json").read_text())["task_key"] == tasks[1].key()
    assert again["results"]["b"]["learned_residual_deg"] == out["results"]["b"]["learned_residual_deg"]
    # a fine-tune starts from the given model: at its epoch 0 it is that model
    ft = SweepTask("ft", coupling=0.0, settings={**TOY, "snapshots": (0,)}, quick_data=True, n_angle_samples=50,
                   n_control_trials=0, init=str(tmp_path / "a" / "final.pt"))
    res = run_sweep([ft], tmp_path, n_workers=1)["results"]["ft"]
    start, given = res["learned_residual_deg_by_epoch"]["0"], out["results"]["a"]["learned_residual_deg"]
    assert start == pytest.approx(given, rel=1e-6)  # float32 weights saved again: equal to round-off


def test_sweep_groups_the_tasks_that_can_share_a_step():
    """Seeds, couplings, learning rates and loss weights share an ensemble; another batch or horizon does not, nor
    the acceleration term (evaluated per run); groups are balanced and at most the ensemble size."""
    from rolnn.systems.pendulum.sweep_tasks import ensemble_key, group_tasks, sweep_tasks

    recipe = sweep_tasks((0.0, 0.4), (0, 1, 2), 250, 50)
    x10 = sweep_tasks((0.0,), (0,), 250, 50, "lnn_x10")
    small = sweep_tasks((0.0,), (0, 1), 250, 50, "more_steps")
    h50 = sweep_tasks((0.0,), (0, 1), 250, 50, "horizon_50")
    acc = sweep_tasks((0.0,), (0, 1), 250, 50, "accel")
    assert len({ensemble_key(t) for t in recipe + x10}) == 1
    assert len({ensemble_key(t) for t in recipe + small + h50}) == 3
    groups = group_tasks(recipe + x10 + small + h50 + acc, 4)
    assert sorted(len(g) for g in groups) == [1, 1, 2, 2, 3, 4]
    assert {t.name for t in groups[0] + groups[1]} == {t.name for t in recipe + x10}
    assert all(len(g) == 1 for g in groups if g[0].name.startswith("accel"))
    assert group_tasks(recipe, 1) == [[t] for t in recipe]
    with pytest.raises(ValueError, match="ensemble must be"):
        group_tasks(recipe, 0)


def test_lnn_weight_scales_only_the_lnn_terms():
    import torch

    from rolnn.core.model import LossTerms
    from rolnn.core.training import TrainSettings, training_objective

    terms = LossTerms(torch.tensor(1.0), torch.tensor(2.0), torch.tensor(3.0), torch.tensor(0.5))
    assert float(training_objective(terms, TrainSettings())) == float(terms.total) == 6.5  # the paper's loss
    assert float(training_objective(terms, TrainSettings(lnn_weight=10.0))) == pytest.approx(1.0 + 50.0 + 0.5)
    with pytest.raises(ValueError, match="lnn_weight"):
        TrainSettings(lnn_weight=0.0)


def test_sweep_tasks_of_a_change_share_the_recipe_and_equal_compute():
    from rolnn.systems.pendulum.sweep_tasks import CHANGES, RECIPE, sweep_tasks

    base = sweep_tasks((0.0, 0.4), (0, 1), 250, 50)
    assert [t.name for t in base] == ["c0_s0", "c0_s1", "c0.4_s0", "c0.4_s1"]
    assert all(t.settings["batch_size"] == RECIPE["batch_size"] and t.settings["epochs"] == 250 for t in base)
    h50 = sweep_tasks((0.0,), (0,), 250, 50, "horizon_50")[0]
    assert h50.name == "horizon_50_c0_s0" and h50.settings["horizon"] == 50
    assert h50.settings["epochs"] * 50 == 250 * 10  # windows 5x longer, 1/5 of the epochs
    for change in CHANGES:
        (t,) = sweep_tasks((0.4,), (0,), 250, 50, change)
        assert t.key() != base[2].key() and t.name.startswith(change)
    (ft,) = sweep_tasks((0.4,), (0,), 150, 50, "lnn_x10", init="data/checkpoints/pendulum_coupled/final.pt")
    assert ft.name == "ft_lnn_x10_c0.4_s0" and ft.init.endswith("final.pt")


def test_task_rows_separate_the_recipe_from_the_changes():
    from rolnn.systems.pendulum.sweep import task_rows

    def result(name, coupling, seed):
        return {"task": {"name": name, "coupling": coupling, "seed": seed}, "epochs": 250,
                "euclidean_residual_deg": {"median": coupling}, "learned_residual_deg": {"median": 1.0},
                "learned_residual_deg_by_epoch": {"0": {"median": 50.0}, "250": {"median": 1.0}},
                "training_seconds": 60.0, "regulation": {"ratio_to_pd": 0.5, "lift_floor_median": 0.2}}

    names = [("c0.4_s0", 0.4, 0), ("c0_s0", 0.0, 0), ("c0_s1", 0.0, 1), ("lnn_x10_c0_s0", 0.0, 0),
             ("ft_c0.4_s0", 0.4, 0), ("ft_lnn_x10_c0.4_s0", 0.4, 0), ("accel_c0_s0", 0.0, 0),
             ("ft_accel_x10_c0.4_s0", 0.4, 0)]
    summary = {"coupling_sweep": {"results": {n: result(n, c, s) for n, c, s in names}}}
    rows = task_rows(summary)
    assert [r["name"] for r in rows] == ["c0_s0", "c0.4_s0"]
    assert rows[0]["by_epoch"] == {0: 50.0, 250: 1.0} and rows[0]["training_minutes"] == 1.0
    assert [r["name"] for r in task_rows(summary, seeds=(0, 1))] == ["c0_s0", "c0_s1", "c0.4_s0"]
    assert [r["name"] for r in task_rows(summary, change="lnn_x10")] == ["lnn_x10_c0_s0"]
    assert [r["name"] for r in task_rows(summary, finetuned=True)] == ["ft_c0.4_s0"]
    assert [r["name"] for r in task_rows(summary, change="lnn_x10", finetuned=True)] == ["ft_lnn_x10_c0.4_s0"]
    # a change whose name begins with another's is told apart
    assert [r["name"] for r in task_rows(summary, change="accel")] == ["accel_c0_s0"]
    assert task_rows(summary, change="accel", finetuned=True) == []
    assert [r["name"] for r in task_rows(summary, change="accel_x10", finetuned=True)] == ["ft_accel_x10_c0.4_s0"]
    assert task_rows({}) == []


def test_summary_merges_side_by_side_sweeps_and_gathers_task_folders(tmp_path):
    from rolnn.systems.pendulum.sweep import gather, merge_into_summary

    path = tmp_path / "orthogonality.json"
    merge_into_summary(path, exact={"quick": True})
    merge_into_summary(path, update={"c0_s0": {"x": 1}}, failures={"c0.4_s0": "boom"})
    merge_into_summary(path, update={"c0.4_s0": {"x": 2}})  # a second sweep: both kept, the failure superseded
    merge_into_summary(path, failures={"control:c0_s0": "no circles"})  # a failed control run keeps the training
    assert json.loads(path.read_text())["coupling_sweep"]["results"]["c0_s0"] == {"x": 1}
    merge_into_summary(path, update={"c0_s0": {"x": 1, "control": {}}})  # and a later control supersedes it
    s = json.loads(path.read_text())
    assert s["exact"] == {"quick": True}
    assert set(s["coupling_sweep"]["results"]) == {"c0_s0", "c0.4_s0"} and not s["coupling_sweep"]["failures"]
    assert "recipe" in s["coupling_sweep"] and "lnn_x10" in s["coupling_sweep"]["changes"]
    (tmp_path / "runs" / "a").mkdir(parents=True)
    (tmp_path / "runs" / "a" / "result.json").write_text(json.dumps({"task": {"name": "a"}, "y": 3}))
    (tmp_path / "runs" / "b").mkdir()  # unfinished: no result.json
    assert gather(tmp_path / "runs") == {"a": {"task": {"name": "a"}, "y": 3}}


def test_gather_attaches_the_control_headline(tmp_path):
    from rolnn.systems.pendulum.sweep import gather

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "result.json").write_text(json.dumps({"task": {"name": "a"}}))
    (tmp_path / "a" / "control.json").write_text(json.dumps({"regulation": {"ratio_to_pd": {"paper_gains": 0.7}}}))
    assert gather(tmp_path)["a"]["control"]["regulation"]["ratio_to_pd"]["paper_gains"] == 0.7


def test_run_control_refuses_unnamed_couplings_and_untrained_tasks(tmp_path):
    from rolnn.systems.pendulum.sweep_scores import run_control

    with pytest.raises(ValueError, match="not a named pendulum variant"):
        run_control(SweepTask("c0.2_s0", coupling=0.2), tmp_path)
    with pytest.raises(FileNotFoundError, match="train it first"):
        run_control(SweepTask("c0_s0", coupling=0.0), tmp_path)


@pytest.mark.slow
def test_sweep_workers_are_single_threaded(tmp_path, monkeypatch):
    """Numba reads NUMBA_NUM_THREADS at import: an idle pool of spinning OpenMP threads made each worker's steps
    2.5-3.5x slower on two cores; the LocalCluster's workers must start with one thread everywhere."""
    from rolnn.runner import SINGLE_THREAD_ENV

    def environment(task: SweepTask, root: str) -> dict:
        import os

        import numba

        return {**{k: os.environ.get(k) for k in SINGLE_THREAD_ENV}, "numba": numba.config.NUMBA_NUM_THREADS}

    for k in SINGLE_THREAD_ENV:  # not inherited from this process (conftest sets NUMBA_NUM_THREADS)
        monkeypatch.delenv(k, raising=False)
    out = run_sweep([SweepTask("env")], tmp_path, n_workers=1, fn=environment)
    assert out["results"]["env"] == {**SINGLE_THREAD_ENV, "numba": 1}


def test_control_headline_files_a_task_without_test_problems(monkeypatch):
    """A model for which no circle can be drawn keeps its regulation numbers; tracking holds the sampler's error."""
    import rolnn.systems.pendulum.experiments as ex

    def no_circles(*args, **kwargs):
        raise RuntimeError("no circle stayed inside the model's latent box in 400 draws")

    class Result:  # two trials of a regulation run: RO-LNN error 1 -> 0.5, PD 1 -> 1
        t = np.linspace(0.0, 1.0, 11)
        errors = {"rolnn": np.tile(np.linspace(1.0, 0.5, 11), (2, 1)), "pd": np.ones((2, 11))}
        diverged = {"rolnn": [], "pd": []}

    monkeypatch.setattr(ex, "run_tracking", no_circles)
    monkeypatch.setattr(ex, "run_regulation", lambda *a, **k: Result())
    gains = ex.Gains((1.0,) * 3, (1.0,) * 3, (1.0,) * 15, (1.0,) * 15)
    monkeypatch.setattr(ex, "designed_regulation_gains", lambda *a, **k: gains)
    monkeypatch.setattr(ex, "designed_tracking_gains", lambda *a, **k: gains)
    from rolnn.systems.pendulum.config import QUICK_SCALE, pendulum_params
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    setup = PendulumSetup.of(AugmentedPendulum(pendulum_params("coupled")), object(), QUICK_SCALE,
                             train=type("Data", (), {"q": np.zeros((1, 1, 15))})())
    out = ex.control_headline(setup, n_trials=2)
    assert out["tracking"] == {"measure": "time_average", "error": "RuntimeError: no circle stayed inside the "
                                                                    "model's latent box in 400 draws"}
    assert out["regulation"]["ratio_to_pd"]["paper_gains"] == pytest.approx(0.6)  # the mean over t > 0.5 s


def test_the_sweep_cli_checks_init_before_any_data_and_fails_when_a_task_fails(tmp_path, monkeypatch, capsys):
    from rolnn.systems.pendulum import sweep

    with pytest.raises(SystemExit) as stop:  # before the fix: the workers loaded the data, then FAILED, exit 0
        sweep.main(["coupling", "--values", "0.3", "--epochs", "1", "--init", "data/checkpoints/nosuch/final.pt",
                    "--root", str(tmp_path)])
    assert stop.value.code == 2 and "no such model" in capsys.readouterr().err

    def failing(tasks, root, **kw):
        return {"results": {}, "failures": {t.name: "RuntimeError: boom" for t in tasks}}

    monkeypatch.setattr(sweep, "run_sweep", failing)
    monkeypatch.setattr(sweep, "merge_into_summary", lambda *a, **k: None)
    monkeypatch.setenv("ROLNN_RESULTS", str(tmp_path / "results"))
    code = sweep.main(["coupling", "--values", "0.3", "--epochs", "1", "--root", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 1 and "FAILED" in out and "1 of 1 tasks failed" in out


def test_a_long_residual_curve_is_a_table_that_fits_the_column():
    from rolnn.systems.pendulum.orthogonality import curve_table

    epochs = (0, 10, 100, 250, 500, 750, 1000, 1250, 1500, 1750, 2000, 2250, 2500, 2750, 3000)
    curve = {e: 60.0 - e / 60 for e in epochs}
    lines = curve_table(curve, "paper").splitlines()
    assert len(lines) == 5 and all(line.count("|") == 10 for line in lines)  # 8 epochs a row, not 15 columns
    assert lines[0].startswith("| epochs | 0 | 10 |") and lines[3].startswith("| **epochs** | **1500** |")
    assert lines[4] == "| paper | 35.0 | 30.8 | 26.7 | 22.5 | 18.3 | 14.2 | 10.0 |  |"
