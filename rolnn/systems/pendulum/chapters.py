"""The pendulum's chapters (01 the system, 02 learning, 02b orthogonality, 03 regulation, 04 tracking, 05 ISS) for
the book's registry (:mod:`rolnn.chapters`): their results files, the sanity checks of each (assert statements,
run by ``tests/test_notebooks.py`` on the quick smoke runs and on the committed paper-scale results), what they read
and need, and their time.
"""

from __future__ import annotations

import math

from rolnn.chapters import Chapter, register


def check_augmented_pendulum(r: dict) -> None:
    counts = ("n_unforced", "n_regulation", "n_tracking")
    assert r["n_train_trajectories"] == sum(r["train_settings"][k] for k in counts)
    assert 0 <= r["energy_defect_max"] < 1e-4  # simulator, model and coordinates agree on energy
    assert r["mesh_peak_m"]["median"] < 0.1 < r["pend_peak_rad"]["median"]  # the mesh is the small part
    assert r["pca_rmse"]["3"] > r["pca_rmse"]["6"] > r["pca_rmse"]["12"] > 0
    if r["variant"] == "paper":  # block-diagonal h: the submanifold is flat in the mesh, PCA attains the floor
        assert r["pca3_over_floor"] <= 1.0 + 1e-9
    else:  # coupled: the pendulum bends it into the mesh coordinates; a linear 3-D reduction is worse
        assert r["pca3_over_floor"] > 1.0


def check_training(r: dict) -> None:
    assert 0 < r["epochs_reached"] <= r["epochs_planned"]
    assert all(v >= 0 for v in r["final_loss"].values())
    assert math.isclose(r["final_loss"]["total"], sum(v for k, v in r["final_loss"].items() if k != "total"),
                        rel_tol=1e-6)
    assert 0 < r["test_reconstruction_rmse"]["q"] < 1.0
    assert r["rollout_rmse_h10"]["q"] <= r["rollout_rmse_1s"]["q"]  # errors grow with the horizon
    for s in r["residual_angle_deg"].values():
        assert 0 <= s["q25_deg"] <= s["median_deg"] <= s["q75_deg"] <= 90
    assert "0" in r["residual_angle_deg"]
    dyn = r["dynamics_by_epoch"]  # the latent dynamics of the same snapshots
    assert set(dyn) == set(r["residual_angle_deg"]) and r["n_dynamics_states"] > 0
    for d in dyn.values():
        assert d["gravity_norm_ratio"] >= 0 and -1 <= d["gravity_cosine"] <= 1
        assert d["gravity_acceleration_error"] >= 0 and 0 <= d["acceleration_error"] <= d["acceleration_error_p90"]
        assert d["feedforward_error"] >= 0 and d["feedforward_nominal"] >= 0  # check (c) on the tracking circles


def _check_stats(stats: dict) -> None:
    for s in stats.values():
        for key in ("final", "time_average"):
            q = s[key]
            assert q["q25"] <= q["median"] <= q["q75"]
            assert q["q25"] >= 0


def check_regulation(r: dict) -> None:
    assert set(r["statistics"]) == {"rolnn", "linear_intrusive", "pd", "rolnn_designed"}
    _check_stats(r["statistics"])
    assert len(r["designed_gains"]["Kp"]) == 3 and min(r["designed_gains"]["Kd"]) > 0
    assert all(isinstance(c["reproduced"], bool) and c["numbers"] for c in r["claims"])
    assert r["statistics"]["pd"]["n_diverged"] == 0  # the model-free PD never diverges here
    split = r["setpoint_split"]  # the set points inside / outside the training data's joint range
    assert split["n_inside"] + split["n_outside"] == r["n_trials"] == len(split["inside"])
    rng = split["joint_range_rad"]
    assert all(lo < hi for lo, hi in zip(rng["low"], rng["high"], strict=True))
    assert set(split["median_final"]["inside"]) == set(r["statistics"])


def check_tracking(r: dict) -> None:
    assert set(r["statistics"]) == {"rolnn", "rolnn_designed", "hybrid", "linear_intrusive", "pd"}
    assert len(r["coverage"]) == r["n_trials"]
    assert all(0 <= c["fraction_outside"] <= 1 and c["max_speed_over_train"] >= 0 for c in r["coverage"])
    _check_stats(r["statistics"])
    assert len(r["circles"]) == r["n_trials"]
    for c in r["circles"]:
        assert 0.25 <= c["radius"] <= 0.8 and 0.5 <= c["frequency"] <= 3.0
    assert all(isinstance(c["reproduced"], bool) for c in r["claims"])


def check_orthogonality(r: dict) -> None:
    assert r["n_tasks"] >= 1 and all(e >= 1 for e in r["budget_epochs"])
    for c in r["claims"]:
        assert isinstance(c["reproduced"], bool) and c["numbers"] and c["claim"]


def check_iss(r: dict) -> None:
    assert r["n_runs"] == len(r["runs"]) >= 2
    assert 0 <= r["n_held"] <= r["n_computable"] <= r["n_runs"] - r["n_diverged"]
    for run in r["runs"]:
        if run["diverged"]:
            continue
        assert run["delta_max"] >= 0 and run["delta_theta_max"] >= 0
        c = run["constants"]
        if c.get("computable"):
            assert c["v1"] > 0 and c["v1_prime"] > 0 and c["lambda"] > 0 and c["gamma"] > 0
            assert run["held"] == (run["max_ratio"] <= 1.0)


register(
    Chapter("01_augmented_pendulum", ("augmented_pendulum",), {"augmented_pendulum": check_augmented_pendulum},
            warm_up=("pendulum",), seconds=17),
    Chapter("02_learning", ("training",), {"training": check_training}, depends=("01_augmented_pendulum",),
            warm_up=("fused_kernels", "pendulum"), seconds=35),
    Chapter("02b_orthogonality", ("orthogonality_claims",), {"orthogonality_claims": check_orthogonality},
            depends=("02_learning",), seconds=10),
    Chapter("03_regulation", ("regulation",), {"regulation": check_regulation}, warm_up=("pendulum",), seconds=45),
    Chapter("04_tracking", ("tracking",), {"tracking": check_tracking}, warm_up=("pendulum",), seconds=47),
    Chapter("05_iss", ("iss",), {"iss": check_iss}, warm_up=("pendulum",), seconds=27),
)
