"""DESIGN section 9: the exact Euclidean-vs-M residual angle, and the Dask sweep runner on a toy sweep."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rolnn.sweep import SweepTask, exact_angles, run_sweep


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
    reg = a["regulation"]
    assert set(reg["final_error_median"]) == {"rolnn", "pd"} and reg["n_trials"] == 1
    assert reg["ratio_to_pd"] == pytest.approx(reg["final_error_median"]["rolnn"] / reg["final_error_median"]["pd"])
    assert 0.0 <= reg["lift_floor_median"] <= 1.0
    assert "regulation" not in out["results"]["b"]
    assert out["results"]["a"]["euclidean_residual_deg"]["median"] < 1e-9
    assert out["results"]["b"]["euclidean_residual_deg"]["median"] > 1.0
    # resume: a finished task is skipped, a task without its result is recomputed (from its checkpoints)
    (tmp_path / "b" / "result.json").unlink()
    again = run_sweep(tasks, tmp_path, n_workers=2)
    assert again["results"]["a"]["skipped"] and not again["results"]["b"]["skipped"]
    assert json.loads((tmp_path / "b" / "result.json").read_text())["task_key"] == tasks[1].key()
    assert again["results"]["b"]["learned_residual_deg"] == out["results"]["b"]["learned_residual_deg"]
