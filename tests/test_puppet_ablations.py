"""The puppet ablations (H1: the bar observed; H2: longer windows; the recording rate) at tiny settings."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from rolnn.systems.puppet import ablations as ab
from rolnn.systems.puppet import adopted, report
from rolnn.systems.puppet.config import QUICK_PUPPET_REGULATION
from rolnn.systems.puppet.scene import Puppet


def test_ablations_share_the_budget_and_differ_in_one_property():
    base = ab.ABLATIONS["baseline"]
    assert base.settings().epochs == 1000 and base.settings().horizon == 10
    for a in ab.ABLATIONS.values():
        s = a.settings()
        assert s.epochs * s.horizon == ab.BUDGET and s.n_windows == base.n_windows
        assert 0 in s.snapshots and s.epochs in s.snapshots
        assert {k for k, v in dataclasses.asdict(a).items() if v != dataclasses.asdict(base)[k]} <= {
            "name", "record_hz", "horizon", "observe_bar", "exciting", "effect_weight", "bar_input"}
    assert ab.ABLATIONS["bar_observed"].model_config().dims[0] == 360
    assert len({a.key() for a in ab.ABLATIONS.values()}) == len(ab.ABLATIONS)
    with pytest.raises(ValueError, match="identifier"):
        ab.Ablation("two words")


def test_bar_observed_puppet_appends_the_bar_and_keeps_the_body():
    plain, bar = Puppet(), Puppet(observe_bar=True)
    assert (plain.n, plain.n_body, bar.n, bar.n_body) == (351, 351, 360, 351)
    qpos, qvel = plain.initial_state()
    q, qd = plain.observe_state(qpos, qvel)
    qb, qdb = bar.observe_state(qpos, qvel)
    np.testing.assert_array_equal(qb[:351], q)
    np.testing.assert_array_equal(qdb[:351], qd)
    bar_z = qb[351:].reshape(3, 3)[:, 2]
    assert np.allclose(bar_z, bar.params.bar_height - 0.015, atol=0.02)  # the bar's points, at its height
    tr = bar.simulate(lambda t, q, qd: np.array([0.0, 0.0, 0.5]), 0.05)
    assert tr.q.shape[1] == 360 and np.all(np.isfinite(tr.q))


def test_a_tiny_ablation_trains_resumes_and_is_scored(tmp_path):
    tiny = ab.Ablation("tiny", horizon=3, epochs=2, n_windows=8)
    settings = dataclasses.replace(QUICK_PUPPET_REGULATION, n_candidates=1, pulse_seconds=(0.3, 0.5), settle=0.6,
                                   duration=0.6)
    stopped = ab.run_task(tiny, tmp_path, max_seconds=1e-9, settings=settings, grid=(1.0,))
    assert stopped == {"stopped": 1, "of": 2}  # out of time after one epoch: a checkpoint to resume
    r = ab.run_task(tiny, tmp_path, settings=settings, grid=(1.0,))
    assert r["epochs"] == 2 and r["key"] == tiny.key() and isinstance(r["predictive"], bool)
    assert -1 <= r["actuation"]["median_cos"] <= 1 and r["regulation"]["kd_full"] == 1.0
    assert json.loads((tmp_path / "tiny" / "result.json").read_text())["epochs"] == 2
    assert r["grid"] == [1.0] and r["regulation"]["at_grid_edge"]  # a one-point grid: its only k is an edge
    assert set(ab.gather(tmp_path)) == {"tiny"} and "| tiny | 2 |" in report.table(ab.gather(tmp_path))
    assert ab.run_task(tiny, tmp_path, settings=settings, grid=(1.0,)) == r  # scored once: the stored result
    assert ab.ABLATIONS["baseline"] == ab.Ablation("baseline") != ab.Ablation("baseline", seed=1)


def _result(cos: float | None, finals: list[float | None], initial: float = 50.0) -> dict:
    act = {"diverged": "blew up"} if cos is None else {"median_cos": cos, "fraction_cos_above_0.5": 0.0}
    return {"ablation": {}, "epochs": 10, "training_seconds": 1.0, "actuation": act, "grid": [1.0],
            "prediction": {"horizons_s": [1.0], "error_mm": [[5.0]], "motion_mm": [[9.0]]},
            "regulation": {"kd_full": 1.0, "final_mm": finals, "initial_mm": [initial] * len(finals),
                           "final_abs_u": [0.0] * len(finals)},
            "predictive": cos is not None and cos > ab.PREDICTIVE_COS}


def test_adoption_is_by_validation_regulation_then_cosine_and_the_record_says_why():
    results = {"a": _result(0.9, [40.0, 45.0, 30.0]), "b": _result(0.1, [5.0, 45.0, 10.0]),
               "c": _result(None, [None, None, None]), "d": _result(0.6, [5.0, 10.0, 45.0])}
    assert ab.validation_ratio(results["b"]) == pytest.approx(0.2)  # the median of 0.1, 0.9, 0.2
    assert ab.validation_ratio(results["c"]) == float("inf")
    assert ab.adopt(results) == "d"  # b and d tie on the median ratio 0.2; d's input is the more predictive
    rec = ab.record(results)
    assert rec["adopted"] == "d" and rec["ablations"]["c"]["validation_ratio"] == float("inf")
    text = report.status_text(rec, ["horizon_250"])
    assert "not yet scored: horizon_250 (python -m rolnn.systems.puppet.ablations horizon_250)" in text
    assert "adopted on the validation references: d (median final / initial distance 0.20)" in text
    diag = ab.predictive_diagnosis(results)
    assert diag.reproduced is True and "c diverged" in diag.numbers and "a 0.90" in diag.numbers
    assert ab.predictive_diagnosis({"b": results["b"]}).reproduced is False
    with pytest.raises(ValueError, match="no scored ablation"):
        ab.adopt({})


def test_the_adopted_set_up_is_compared_on_validation_and_test_references():
    val = _result(0.3, [10.0, 25.0, 5.0])  # ratios 0.2, 0.5, 0.1: median 0.2
    test = [{"controllers": {"rolnn": {"initial_mm": 40.0, "final_mm": f, "diverged": f is None}}}
            for f in (60.0, None, 8.0)]  # 1.5, diverged (inf), 0.2: median 1.5
    text = report.validation_vs_test_text("x", val, test)
    assert "median final / initial distance 0.20 (0.20, 0.50, 0.10 on the validation" in text
    assert "the same ratio is 1.50 (1.50, diverged, 0.20): higher than its validation score" in text
    test[0]["controllers"]["rolnn"]["final_mm"] = 4.0
    assert "ratio is 0.20 (0.10, diverged, 0.20): at most its validation score" in report.validation_vs_test_text(
        "x", val, test)
    # a long run's model is compared with its own validation regulation, not the budget run's score
    shown = {"epoch": 1590, "kd_full": 3.0, "initial_mm": [50.0, 50.0, 50.0], "final_mm": [5.0, 40.0, None]}
    text = report.validation_vs_test_text("x", {**val, "epochs": 1000}, test, shown)
    assert "0.20 (0.20, 0.50, 0.10 on the validation references) at its budget, epoch 1000" in text
    assert "the model shown, epoch 1590, scores 0.80 (0.10, 0.80, diverged) on the same references" in text
    assert "ratio is 0.20 (0.10, diverged, 0.20): at most that validation score" in text


def test_the_later_tests_answer_by_the_cosine_rule_and_name_what_is_missing():
    effect = {**_result(0.38, [10.0]), "ablation": {"effect_weight": 1.0}}
    effect["actuation"]["median_latent_cos"] = 0.62
    text = report.later_tests_verdict({"effect": effect}, 0.5)
    assert "`effect` 0.38 (w = 1; latent 0.62), threshold 0.5. Below it on every set-up scored" in text
    assert "Not scored yet: `effect_low`, `effect_exciting`." in text and "not scored yet (`bar_input`)" in text
    bar = {**_result(0.7, [10.0]), "ablation": {"effect_weight": 0.0}}
    bar["actuation"]["median_latent_cos"] = 0.8
    text = report.later_tests_verdict({"effect": effect, "bar_input": bar}, 0.5)
    assert "`bar_input` 0.70 (latent 0.80), threshold 0.5. Above it on `bar_input`: with the bar's angles" in text
    text = report.later_tests_verdict({"effect": effect}, 0.5, {"effect_exciting": {"epoch": 255}})
    assert ("Diverged in training, so not scored: `effect_exciting` (non-finite loss at epoch 255). Not scored yet: "
            "`effect_low`.") in text


def test_effect_exciting_waits_for_the_weight_its_rule_picks(tmp_path):
    assert "score effect and effect_low first" in ab.effect_exciting_rule({})
    assert "score effect_low first" in ab.effect_exciting_rule({"effect": _result(0.38, [10.0])})
    registered = ab.ABLATIONS["effect_exciting"].effect_weight
    high, low = (_result(0.38, [10.0]), _result(0.2, [10.0])) if registered == 1.0 else (
        _result(0.2, [10.0]), _result(0.38, [10.0]))
    assert ab.effect_exciting_rule({"effect": high, "effect_low": low}) is None  # the registered weight wins
    why = ab.effect_exciting_rule({"effect": low, "effect_low": high})
    assert why and "change its weight" in why
    with pytest.raises(SystemExit):  # named on the command line before the rule can be applied: refused
        ab.main(["effect_exciting", "--root", str(tmp_path)])


def test_the_ablation_figure_draws_every_ablation():
    from rolnn.systems.puppet.plots import plot_ablations

    rec = ab.record({"a": _result(0.3, [40.0, None]), "b": _result(None, [10.0, 20.0])})
    fig = plot_ablations(rec, 0.2, 0.5)
    left, right = fig.axes
    assert [t.get_text() for t in left.get_xticklabels()] == ["a", "b"] and len(left.patches) == 2
    assert sum(len(c.get_offsets()) for c in right.collections) == 4


def test_an_adopted_ablation_continues_into_its_own_run_as_one_uninterrupted_training(tmp_path):
    import torch

    tiny = ab.Ablation("tiny", horizon=3, epochs=2, n_windows=8)
    ab.train_task(tiny, tmp_path / "abl")
    with pytest.raises(ValueError, match="continue to more"):
        adopted.continue_adopted(tiny, 2, tmp_path / "abl", tmp_path / "ck")
    with pytest.raises(ValueError, match="train the ablation to its budget first"):
        adopted.continue_adopted(ab.Ablation("other", horizon=3, epochs=2, n_windows=8), 4, tmp_path / "abl",
                            tmp_path / "ck")
    cont, log = adopted.continue_adopted(tiny, 4, tmp_path / "abl", tmp_path / "ck")
    assert [e["epoch"] for e in log] == list(range(5)) and (tmp_path / "ck" / "puppet_tiny" / "final.pt").is_file()
    meta = json.loads((tmp_path / "ck" / "puppet_tiny" / "log.json").read_text())["meta"]
    assert meta["system"]["continued_from"] == "abl/tiny epoch 2"
    whole, _ = ab.train_task(dataclasses.replace(tiny, epochs=4), tmp_path / "whole")
    for (k, a), b in zip(cont.state_dict().items(), whole.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    # the chapter's view of the adopted model: its log (budget epochs included) and the cosine along the training
    log, planned = adopted.adopted_log(tiny, 3, tmp_path / "abl", tmp_path / "ck")
    assert [e["epoch"] for e in log] == [0, 1, 2, 3] and planned == 4
    log, planned = adopted.adopted_log(tiny, 9, tmp_path / "abl", tmp_path / "nowhere")  # no long run: the budget's
    assert [e["epoch"] for e in log] == [0, 1, 2] and planned == 2
    further, _ = adopted.continue_adopted(tiny, 6, tmp_path / "abl", tmp_path / "ck")  # on past its epoch-4 snapshot
    puppet = Puppet()
    from rolnn.systems.puppet.checks import step_response_runs

    runs = step_response_runs(puppet, [puppet.initial_state()], 0.5, 0.2)
    data = ab.data_for(tiny)
    scan = adopted.adopted_snapshot_scan(tiny, further.double(), 6, runs, data, tmp_path / "abl", tmp_path / "ck")
    assert [(r["snapshot"], r["epoch"]) for r in scan] == [
        ("budget/epoch_0000", 0), ("budget/epoch_0001", 1), ("budget/epoch_0002", 2), ("long/epoch_0004", 4),
        ("adopted", 6)]
    assert all(-1 <= r["median_cos"] <= 1 and r["median_potential_force"] >= 0 for r in scan)


def test_exciting_commands_stay_in_range_and_the_older_tasks_keep_their_keys(tmp_path):
    """The exciting set-up (issue: the puppet's input map): random steps and multisines within the paper's speed
    range, deterministic, after the paper's 18 runs in the data; the tasks scored before it keep their keys (a
    new field counts only where it is set), so their stored results stay valid."""
    from rolnn.systems.puppet.commands import EXCITING_MAX_SPEED, exciting_command
    from rolnn.systems.puppet.data import exciting_combos, generate_puppet_dataset, run_command

    old = ("baseline", "bar_observed", "horizon_100", "horizon_250", "native_100hz")
    assert {k: ab.ABLATIONS[k].key() for k in old} == {
        "baseline": "53f92017374d9a86", "bar_observed": "b923e5c26d8d81e0", "horizon_100": "b3876576d0fbe49d",
        "horizon_250": "7480400228e75f00", "native_100hz": "2ecf6fd6c9718138"}  # the keys before the field existed
    t = np.arange(0.0, 10.0, 0.01)
    for kind in ("steps", "multisine"):
        u = np.array([exciting_command(kind, 3)(x, None, None) for x in t])
        again = np.array([exciting_command(kind, 3)(x, None, None) for x in t])
        np.testing.assert_array_equal(u, again)
        speed = np.linalg.norm(u, axis=1)
        assert speed.max() <= EXCITING_MAX_SPEED + 1e-12 and speed.max() > 0.3
        assert np.linalg.matrix_rank(u[::50], tol=1e-3) == (3 if kind == "steps" else 1)  # directions
    steps = np.array([exciting_command("steps", 3)(x, None, None) for x in t])
    assert len(np.unique(steps[:, 0])) >= 5  # several holds in 10 s
    with pytest.raises(ValueError, match="kind"):
        exciting_command("chirp", 0)
    assert exciting_combos(2) == [(-1, 0), (-1, 1), (-2, 0), (-2, 1)]
    with pytest.raises(ValueError, match="combo"):
        run_command((-3, 0), 1.0)
    ds = generate_puppet_dataset(duration=0.5, combos=[(0, 1)], directory=tmp_path, progress=False, exciting=1)
    assert ds.combos.tolist() == [[0, 1], [-1, 0], [-2, 0]] and ds.q_rec.shape[0] == 3
    np.testing.assert_allclose(ds.u_native[1, 0], exciting_command("steps", 0, 0.5)(0.0, None, None), atol=1e-6)
    plain = generate_puppet_dataset(duration=0.5, combos=[(0, 1)], directory=tmp_path, progress=False)
    assert plain.meta["hash"] != ds.meta["hash"] and plain.q_rec.shape[0] == 1
    assert ab.ABLATIONS["exciting"].exciting == 9 and ab.ABLATIONS["exciting"].settings().epochs == 1000
    assert ab.ABLATIONS["exciting"].key() == "9394c93425c91134"  # trained by the code before the input-effect field
    effect = ab.ABLATIONS["effect"]
    assert effect.settings().effect_weight == ab.EFFECT_WEIGHTS[1] and effect.settings().epochs == 1000
    assert ab.ABLATIONS["effect_low"].effect_weight == ab.EFFECT_WEIGHTS[0] and ab.ABLATIONS["effect_exciting"].exciting


def _scored(cos: float | None, final: float = 10.0) -> dict:
    act = {"diverged": True} if cos is None else {"median_cos": cos}
    return {"actuation": act, "regulation": {"final_mm": [final], "initial_mm": [50.0]},
            "predictive": cos is not None and cos > 0.5}


def test_the_exciting_verdict_follows_the_rule_fixed_in_advance():
    """Issue (the puppet's input map), item 1: above 0.5 on every seed scored -> unidentifiable from the paper's
    data; on some seeds only -> not shown; below on all -> not (only) unidentifiable; seed 0 is the budget run."""
    from rolnn.systems.puppet.report import exciting_verdict, seed_rows, seed_table

    base = {"baseline": _scored(0.32)}
    assert "not scored yet" in exciting_verdict(base, {}, 0.5)
    rows = seed_rows({"exciting_seed1": _scored(0.61, 5.0)}, {**base, "exciting": _scored(0.7)})
    assert list(rows["exciting"]) == [0, 1] and rows["exciting"][1]["validation_ratio"] == pytest.approx(0.1)
    assert "unidentifiable from the paper's 18 smooth commands" in exciting_verdict(
        {**base, "exciting": _scored(0.7)}, rows, 0.5)
    some = seed_rows({"exciting_seed1": _scored(0.2)}, {**base, "exciting": _scored(0.7)})
    assert "seed(s) 0 only: not shown" in exciting_verdict({**base, "exciting": _scored(0.7)}, some, 0.5)
    none = seed_rows({"exciting_seed1": _scored(None)}, {**base, "exciting": _scored(0.4)})
    text = exciting_verdict({**base, "exciting": _scored(0.4)}, none, 0.5)
    assert "Below it on every seed" in text and "seed 1 diverged" in text
    assert "| exciting | 1 | diverged |" in seed_table(none) and "No seed runs" in seed_table({})


def test_the_seed_check_ranks_set_ups_by_the_median_over_their_seeds_with_a_diverged_seed_as_inf():
    """Issue (the puppet's input map), item 5: the adoption (seed 0) is checked on seeds 1 and 2; a seed whose
    training diverged counts as inf; the set-up lowest over its seeds is named, the rule is not reapplied."""
    results = {"a": _scored(0.3, 10.0), "b": _scored(0.2, 20.0)}  # seed 0: ratios 0.2 and 0.4
    seeds = {"a_seed2": _scored(0.35, 35.0), "b_seed1": _scored(0.25, 15.0), "b_seed2": _scored(0.45, 30.0)}
    failures = {"a_seed1": {"epoch": 7}}
    rows = report.seed_rows(seeds, results, failures)
    check = report.seed_check(rows, "a")
    assert check["by_setup"]["a"]["ratios"] == {"0": pytest.approx(0.2), "1": None, "2": pytest.approx(0.7)}
    assert check["by_setup"]["a"]["n_training_diverged"] == 1
    assert check["by_setup"]["a"]["median_ratio_over_seeds"] == pytest.approx(0.7)  # median of 0.2, 0.7, inf
    assert check["by_setup"]["b"]["median_ratio_over_seeds"] == pytest.approx(0.4)  # of 0.4, 0.3, 0.6
    assert check["lowest_median_over_seeds"] == "b" and not check["adopted_is_lowest"]
    assert check["max_median_cos"] == pytest.approx(0.45)
    text = report.seed_check_text(check, 0.5)
    assert "does not survive its seed check" in text and "`a` 0.20, diverged in training, 0.70 (median 0.70)" in text
    assert "at most 0.5 on every seed" in text
    # the adopted set-up lowest over its seeds: the adoption holds
    assert "not a lucky seed" in report.seed_check_text(report.seed_check(rows, "b"), 0.5)
    # only set-ups with the most seeds are compared (a set-up with one lucky seed cannot win)
    two = report.seed_check(report.seed_rows({"c_seed1": _scored(0.1, 1.0)}, {**results, "c": _scored(0.1, 1.0)},
                                             failures), "a")
    assert two["n_seeds_compared"] == 2 and two["lowest_median_over_seeds"] == "c"
    assert report.seed_check_text(report.seed_check({}, "a"), 0.5) == ""


def test_a_set_up_whose_training_diverged_is_recorded_not_retried_and_shown(tmp_path):
    tiny = ab.Ablation("tiny", horizon=3, epochs=2, n_windows=8)
    folder = tmp_path / "tiny"
    folder.mkdir()
    (folder / "log.json").write_text(json.dumps({"meta": {"system": {"ablation": dataclasses.asdict(tiny)}},
                                                 "epochs": []}))
    record = {"epoch": 2, "last_checkpoint": 1, "losses": "{'total': 0.5, 'input_effect': nan}", "message": "m"}
    (folder / "diverged.json").write_text(json.dumps(record))
    # no training and no scoring: a resume of a deterministic run would repeat the divergence
    assert ab.run_task(tiny, tmp_path, grid=(1.0,)) == {"training_diverged": {k: record[k] for k in (
        "epoch", "last_checkpoint", "losses")}}
    assert ab.training_divergence(dataclasses.replace(tiny, seed=3), tmp_path) is None  # another task's folder
    assert ab.training_failures(tmp_path) == {}  # only registered set-ups (and their seeds) are read
    seeds = tmp_path / "seeds"
    run = ab.seed_variants([ab.ABLATIONS["effect"]], 1)[0]
    (seeds / run.name).mkdir(parents=True)
    (seeds / run.name / "log.json").write_text(json.dumps({"meta": {"system": {"ablation": dataclasses.asdict(run)}},
                                                           "epochs": []}))
    (seeds / run.name / "diverged.json").write_text(json.dumps(record))
    failures = ab.training_failures(seeds)
    assert set(failures) == {"effect_seed1"} and failures["effect_seed1"]["epoch"] == 2
    rows = report.seed_rows({}, {"effect": _result(0.38, [10.0])}, failures)
    assert rows["effect"][1] == {"median_cos": None, "validation_ratio": None, "predictive": False,
                                 "training_diverged_epoch": 2} and rows["effect"][0]["median_cos"] == 0.38
    assert "| effect | 1 | training diverged at epoch 2 (not scored) |" in report.seed_table(rows)
    text = report.status_text(ab.record({"effect": _result(0.38, [10.0])}), [], {"effect_low": record})
    assert "diverged in training (not scored): effect_low (non-finite loss at epoch 2)" in text


def test_a_long_run_that_diverged_is_refused_and_its_last_good_checkpoint_is_the_one_reported(tmp_path):
    """The adopted set-up's long run past its budget (data/checkpoints/puppet_<name>/) diverging in training: a
    resume is refused (it would repeat it), and the chapter says so beside the model it shows, that checkpoint."""
    from rolnn.systems.puppet.chapter import long_run_text

    tiny = ab.Ablation("tiny", horizon=3, epochs=2, n_windows=8)
    ab.train_task(tiny, tmp_path / "abl")
    adopted.continue_adopted(tiny, 3, tmp_path / "abl", tmp_path / "ck")
    assert adopted.long_run_divergence(tiny, tmp_path / "ck") is None and long_run_text("tiny", None) == ""
    record = {"epoch": 5, "last_checkpoint": 3, "losses": "{'total': 1.09, 'ae': 0.99, 'input_effect': nan}",
              "message": "non-finite loss at epoch 5"}
    (tmp_path / "ck" / "puppet_tiny" / "diverged.json").write_text(json.dumps(record))
    d = adopted.long_run_divergence(tiny, tmp_path / "ck")
    assert d == {k: record[k] for k in ("epoch", "last_checkpoint", "losses")}
    with pytest.raises(FloatingPointError, match="diverged in training at epoch 5 .*a resume repeats it"):
        adopted.continue_adopted(tiny, 6, tmp_path / "abl", tmp_path / "ck")
    text = long_run_text("tiny", d)
    assert "diverged in training at epoch 5** (non-finite: input_effect)" in text
    assert "The adopted model is that checkpoint, epoch 3:" in text and text == long_run_text("tiny", d, 3)
    assert "its latest snapshot, epoch 2 (the last good checkpoint: epoch 3)" in long_run_text("tiny", d, 2)


def test_the_seed_check_choice_is_compared_only_where_the_adoption_fails_its_seed_check():
    """Where the adopted set-up also ranks first over its seeds (or nothing is checked), no other model is run."""
    from rolnn.systems.puppet.chapter import AdoptedSection, seed_choice_section

    adopted = AdoptedSection("effect", run={"summary": []})
    holds = {"seed_check": {"lowest_median_over_seeds": "effect", "adopted_is_lowest": True}}
    out = seed_choice_section(holds, None, None, [], {}, np.zeros(1), [], adopted)
    assert out.record["ablation"] is None and "ranks first over its seeds" in out.markdown[0] and not out.figures
    out = seed_choice_section({}, None, None, [], {}, np.zeros(1), [], adopted)
    assert out.record["ablation"] is None and "No seed runs" in out.markdown[0]


def test_a_diverged_test_run_counts_as_inf_in_the_seed_check_choice_and_none_in_its_record():
    from rolnn.systems.puppet.chapter import _median_or_none

    summary = [{"controllers": {"rolnn": {"initial_mm": 50.0, "final_mm": f, "diverged": f is None}}}
               for f in (5.0, None, 40.0)]
    regulation = report.summary_regulation(summary)
    ratios = ab.final_ratios(regulation)
    assert ratios[0] == pytest.approx(0.1) and np.isinf(ratios[1]) and ratios[2] == pytest.approx(0.8)
    assert _median_or_none(regulation) == pytest.approx(0.8)
    assert _median_or_none({"initial_mm": [50.0] * 3, "final_mm": [None, None, 5.0]}) is None
    assert report.ratio_text(ratios[1]) == "diverged" and report.ratio_text(None, "inf") == "inf"
