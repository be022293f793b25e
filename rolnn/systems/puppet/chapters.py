"""The puppet's chapter (06) for the book's registry (:mod:`rolnn.chapters`): its results files (the regulation and
the ablations), the sanity checks of each (assert statements, run by ``tests/test_notebooks.py``), what it needs and
its time.
"""

from __future__ import annotations

import math

import numpy as np

from rolnn.chapters import Chapter, register


def check_puppet(r: dict) -> None:
    sc = r["scene"]
    assert sc["n_observed"] == 351 and sc["nv"] == 33
    assert sc["n_runs"] >= 3 and sc["simulation_seconds"] > 0
    assert 5 < sc["max_mean_keypoint_distance_mm"] < 500  # it moves, and stays bounded
    assert 1 <= sc["pca_components_99"] <= 351
    assert 0 < r["model_epoch"] <= r["epochs_planned"] == 4800 and r["training_hours"] > 0
    assert 0 <= r["reconstruction_mm"]["mean"] <= r["reconstruction_mm"]["p95"]
    assert len(r["gains"]["designed"]["Kd"]) == 6 and min(r["gains"]["designed"]["Kd"]) > 0
    assert len(r["references"]) == r["settings"]["n_references"]
    for ref in r["references"]:
        assert ref["distance_from_initial_mm"] > 5.0
        assert set(ref["controllers"]) == {"rolnn", "rolnn_paper_gains", "zero", "replay", "replay_miscalibrated"}
        for c in ref["controllers"].values():
            if not c["diverged"]:
                assert c["final_mm"] >= 0 and c["final_abs_u"] >= 0
        zero = ref["controllers"]["zero"]
        assert abs(zero["final_mm"] - zero["initial_mm"]) < 0.1 * zero["initial_mm"]  # u = 0 stays put
        # the exact replay ends on its reference (the run lasts as long as the settling that made it)
        assert r["settings"]["duration"] == r["settings"]["settle"]
        assert ref["controllers"]["replay"]["min_mm"] < 0.2 * zero["initial_mm"]
    assert all(isinstance(c["reproduced"], bool) and c["numbers"] for c in r["claims"])
    assert set(r["latent_term_scales"]) == {"potential", "damping", "coriolis", "input_per_unit"}
    assert all(v >= 0 for v in r["latent_term_scales"].values()) and r["weight_decay"] >= 0
    act = r["model_checks"]["actuation"]
    n_starts = 1 + r["settings"]["n_references"]  # the initial pose and each reference
    assert np.shape(act["cos"]) == np.shape(act["ratio"]) == (n_starts, 6) == (len(act["start_labels"]), 6)
    cos = np.array(act["cos"], dtype=float)  # None (a command that does not move the puppet) -> NaN
    scored = ~np.isnan(cos)
    assert act["n_scored"] == scored.sum() >= 4 * n_starts  # at most the two yaws go unscored per start
    lost = np.array(act.get("diverged", np.zeros(cos.shape, dtype=bool)), dtype=bool)  # scored as cosine -1
    assert np.all(cos[lost] == -1) and act.get("n_diverged", 0) == int(lost.sum()) and not np.any(lost & ~scored)
    assert np.all(np.abs(cos[scored]) <= 1) and np.all(np.array(act["ratio"], dtype=float)[scored & ~lost] > 0)
    assert math.isclose(act["median_cos"], float(np.median(cos[scored])), rel_tol=1e-6)
    assert np.all(np.array(act["effect_mm"])[scored] >= 0.01)
    _check_prediction(r["model_checks"]["prediction"], r["settings"]["n_references"])
    for e in r["model_checks"]["by_snapshot"]:
        assert -1 <= e["median_cos"] <= 1 and 0 <= e["epoch"] <= r["model_epoch"]
    from rolnn.evaluation.claims import puppet_regulation_claims

    # the stored verdicts are those of today's claim definitions on the stored references
    assert [c["reproduced"] for c in r["claims"][:3]] == [c.reproduced for c in puppet_regulation_claims(
        r["references"])]
    choice = r.get("seed_check_choice") or {"ablation": None}
    if choice["ablation"] is not None:  # the seed check's first, compared on the test references (not adopted)
        assert r["adopted"] is not None and choice["ablation"] != r["adopted"]["ablation"]
        finals = [(c["controllers"]["rolnn"]["final_mm"], c["controllers"]["rolnn"]["initial_mm"])
                  for c in choice["references"]]
        assert len(finals) == len(r["references"]) == len(choice["test_ratios"])
        for (f, i), x in zip(finals, choice["test_ratios"], strict=True):  # None: that run diverged
            assert (f is None and x is None) or math.isclose(x, f / i)
        from rolnn.evaluation.claims import PUPPET_REACHED_FRACTION

        reached = sum(x is not None and x < PUPPET_REACHED_FRACTION for x in choice["test_ratios"])
        assert choice["n_reached"] == reached and choice["epoch"] > 0
        ratios = [np.inf if x is None else x for x in choice["test_ratios"]]
        assert choice["median_test_ratio"] is None or math.isclose(choice["median_test_ratio"], np.median(ratios))
    ad = r["adopted"]
    if ad is not None:  # the adopted ablation on the same test references; replays shared with the baseline
        assert [c["reproduced"] for c in r["claims"][3:]] == [c.reproduced for c in puppet_regulation_claims(
            ad["references"])]
        assert len(ad["references"]) == len(r["references"]) and ad["epoch"] > 0
        for own, base in zip(ad["references"], r["references"], strict=True):
            assert own["controllers"]["replay"] == base["controllers"]["replay"]
            assert math.isclose(own["distance_from_initial_mm"], base["distance_from_initial_mm"], rel_tol=1e-9)
        assert len(r["claims"]) == 6 and all("adopted set-up" in c["claim"] for c in r["claims"][3:])
        assert 0 < ad["epoch"] <= ad["epochs_planned"] and ad["model"]["training_hours"] > 0
        assert set(ad["model"]["latent_term_scales"]) == set(r["latent_term_scales"])
        ad_act = ad["model_checks"]["actuation"]
        assert np.shape(ad_act["cos"]) == (n_starts, 6) and -1 <= ad_act["median_cos"] <= 1
        _check_prediction(ad["model_checks"]["prediction"], r["settings"]["n_references"])
        epochs = [e["epoch"] for e in ad["model_checks"]["by_snapshot"]]
        assert epochs == sorted(epochs) and all(0 <= e <= ad["epoch"] for e in epochs)
        assert not epochs or (epochs[-1] == ad["epoch"] and epochs[0] == 0)
        # the checks of the model each set of claims is measured on: the baseline's, then the adopted one's
        assert len(r["diagnoses"]) == 2 and "adopted set-up" in r["diagnoses"][1]["claim"]
        assert f"{ad_act['median_cos']:.2f}" in r["diagnoses"][1]["numbers"]
    else:
        assert len(r["claims"]) == 3 and len(r["diagnoses"]) == 1
    assert f"{r['model_checks']['actuation']['median_cos']:.2f}" in r["diagnoses"][0]["numbers"]


def _check_prediction(pred: dict, n_references: int) -> None:
    """A prediction record: errors and motions per reference and horizon, an error None exactly at the horizons
    after its rollout diverged (``diverged_at_s``), the others >= 0."""
    assert np.shape(pred["error_mm"]) == np.shape(pred["motion_mm"]) == (n_references, len(pred["horizons_s"]))
    err = np.array(pred["error_mm"], dtype=float)  # None (after the rollout diverged) -> NaN
    at = np.array([np.inf if d is None else d for d in pred.get("diverged_at_s") or [None] * len(err)])
    assert np.array_equal(np.isnan(err), np.asarray(pred["horizons_s"])[None] >= at[:, None])  # None only after it
    assert np.all(err[~np.isnan(err)] >= 0) and max(pred["horizons_s"]) <= pred["seconds"]
    assert len(pred["initial_error_mm"]) == n_references


def check_puppet_ablations(r: dict) -> None:
    from rolnn.systems.puppet.ablations import ABLATIONS, BUDGET

    failed = set(r.get("training_diverged", {}))
    assert r["budget_epochs_x_horizon"] == BUDGET
    assert set(r["ablations"]) | set(r["missing"]) | failed == set(ABLATIONS)
    assert not set(r["ablations"]) & set(r["missing"]) and not failed & (set(r["ablations"]) | set(r["missing"]))
    for d in r.get("training_diverged", {}).values():
        assert d["epoch"] >= 1 and (d["last_checkpoint"] or 0) < d["epoch"]
    for by_seed in r.get("seeds", {}).values():
        for s in by_seed.values():
            assert ("training_diverged_epoch" in s) == (s["validation_ratio"] is None)
    check = r.get("seed_check", {"by_setup": {}})
    assert set(check["by_setup"]) == set(r.get("seeds", {}))
    for name, c in check["by_setup"].items():
        assert c["ratios"] == {k: v["validation_ratio"] for k, v in r["seeds"][name].items()}
        assert c["n_seeds"] == len(c["ratios"]) and (c["median_ratio_over_seeds"] is None
                                                      or c["median_ratio_over_seeds"] >= 0)
    if check["by_setup"]:
        best = check["lowest_median_over_seeds"]
        assert check["by_setup"][best]["n_seeds"] == check["n_seeds_compared"]
        assert check["adopted_is_lowest"] == (best == r["adopted"])
    for name, a in r["ablations"].items():
        assert a["ablation"]["name"] == name and a["epochs"] * a["ablation"]["horizon"] == BUDGET
        cos = a["actuation"].get("median_cos")
        assert a["predictive"] == (cos is not None and cos > r["predictive_cos"])
        assert cos is None or -1 <= cos <= 1
        g = a["regulation"]
        assert len(g["final_mm"]) == len(g["initial_mm"]) >= 1 and a["validation_ratio"] >= 0
        assert str(g["kd_full"]) in g["sweep"] and float(g["kd_full"]) in a["grid"]
    assert r["adopted"] is None or r["adopted"] in r["ablations"]
    (diag,) = r["diagnoses"]
    assert diag["numbers"] and diag["source"]


register(Chapter("06_puppet", ("puppet", "puppet_ablations"),
                 {"puppet": check_puppet, "puppet_ablations": check_puppet_ablations},
                 warm_up=("stagewise_kernels", "puppet_data"), seconds=106))
