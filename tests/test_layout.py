"""The package's seams: the controller registry, Scale objects, Claim records and the chapters' claim thresholds,
and the puppet chapter's procedure at tiny settings (the code paths a paper-scale build runs)."""

from __future__ import annotations

import dataclasses
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from rolnn import control, systems
from rolnn.control import CONTROLLERS, PD, ConstantReference, LatentPDPlus, TabulatedReference, make_controller
from rolnn.core.model import ROLNN, ModelConfig, load_pretrained
from rolnn.evaluation import Claim
from rolnn.evaluation import claims as cl
from rolnn.paths import write_results
from rolnn.systems.base import Scale, System
from rolnn.systems.pendulum.config import PAPER_SCALE, QUICK_SCALE, QUICK_TRAIN_SET, TRAIN_SET, pendulum_scale
from rolnn.systems.pendulum.controllers import LinearIntrusive
from rolnn.systems.pendulum.experiments import TRACKING_CONTROLLERS
from rolnn.systems.pendulum.experiments import make_controller as pendulum_controller
from rolnn.systems.pendulum.gains import REGULATION_GAINS
from rolnn.systems.puppet import checks as pc
from rolnn.systems.puppet import choices as ps
from rolnn.systems.puppet import experiments as ex
from rolnn.systems.puppet import report as pr
from rolnn.systems.puppet.config import PUPPET_KD_FULL, QUICK_PUPPET_REGULATION, puppet_scale
from rolnn.systems.puppet.scene import Puppet


# --------------------------------------------------------------------------- controllers
def test_registry_builds_every_controller_with_the_gains_of_its_space(pendulum):
    model = ROLNN.from_config(ModelConfig(), dtype=torch.float64)
    zero = np.zeros((5, 15))
    ref = TabulatedReference(1e-3, np.broadcast_to(pendulum.h(np.zeros(15)), (5, 15)), zero, zero)
    expect = {"rolnn": "LatentPDPlus", "hybrid": "HybridLatentPD", "linear_intrusive": "LinearIntrusive", "pd": "PD"}
    q, qd = pendulum.h(np.full(15, 0.01)), np.zeros(15)
    for name in TRACKING_CONTROLLERS:
        ctrl = pendulum_controller(name, ref, REGULATION_GAINS, model, pendulum)
        assert type(ctrl).__name__ == expect[name]
        kp, _ = REGULATION_GAINS.for_space(CONTROLLERS[name].gain_space)
        assert ctrl.Kp.shape == (len(kp), len(kp)) and np.allclose(np.diag(ctrl.Kp), kp)
        assert ctrl(0.0, q, qd).shape == (15,)
    with pytest.raises(ValueError, match="unknown controller"):
        pendulum_controller("lqr", ref, REGULATION_GAINS, model, pendulum)
    with pytest.raises(ValueError, match="no gains of space"):
        REGULATION_GAINS.for_space("joint")


def test_make_controller_says_what_a_controller_needs(pendulum):
    ref = ConstantReference(pendulum.h(np.zeros(15)))
    assert isinstance(make_controller("pd", ref, np.ones(15), np.ones(15)), PD)
    with pytest.raises(ValueError, match="needs the learned model"):
        make_controller("rolnn", ref, np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="needs the pendulum"):
        make_controller("linear_intrusive", ref, np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="needs the system"):
        make_controller("pd_plus", ref, np.ones(15), np.ones(15))
    assert CONTROLLERS["linear_intrusive"] is LinearIntrusive  # registered by the pendulum's own folder
    model = ROLNN.from_config(ModelConfig(), dtype=torch.float64)
    ctrl = make_controller("rolnn", ref, np.ones(3), np.ones(3), model=model, backend="torch")
    assert isinstance(ctrl, LatentPDPlus)


def test_register_refuses_a_class_without_build_or_a_taken_name():
    class NoBuild:
        gain_space = "full"

    with pytest.raises(TypeError, match="build"):
        control.register("nobuild", NoBuild)
    with pytest.raises(ValueError, match="taken"):
        control.register("pd", LinearIntrusive)


# --------------------------------------------------------------------------- scales
def test_scales_are_resolved_once_and_cap_the_trials():
    assert pendulum_scale(False) is PAPER_SCALE and pendulum_scale(True) is QUICK_SCALE
    assert not PAPER_SCALE.quick and QUICK_SCALE.quick and Scale("test").quick
    assert PAPER_SCALE.train_set == TRAIN_SET and QUICK_SCALE.train_set == QUICK_TRAIN_SET
    assert PAPER_SCALE.trials(10, "regulation") == 10 and QUICK_SCALE.trials(10, "regulation") == 3
    assert QUICK_SCALE.trials(10, "tracking") == 2 and QUICK_SCALE.trials(1, "tracking") == 1
    assert puppet_scale(False).gain_grid and puppet_scale(False).snapshot_scan
    assert not puppet_scale(True).gain_grid and not puppet_scale(True).snapshot_scan
    assert PAPER_SCALE.results.name == "results" and QUICK_SCALE.results.name == "quick"


def test_write_results_follows_the_scale(tmp_path, monkeypatch):
    monkeypatch.setenv("ROLNN_RESULTS", str(tmp_path))
    write_results("x", {"a": np.float64(1.5)}, Scale("paper"))
    write_results("x", {"a": 2}, Scale("quick"))
    write_results("x", {"a": 3, "variant": "coupled"}, Scale("paper"))
    paper = json.loads((tmp_path / "x.json").read_text())
    quick = json.loads((tmp_path / "quick" / "x.json").read_text())
    assert paper.pop("provenance")["scale"] == "paper" and paper == {"a": 1.5}
    assert quick.pop("provenance")["scale"] == "quick" and quick == {"a": 2}
    assert json.loads((tmp_path / "coupled" / "x.json").read_text())["a"] == 3
    with pytest.raises(TypeError, match="Scale"):
        write_results("x", {}, "quick")


def test_the_systems_follow_the_protocol():
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

    assert isinstance(AugmentedPendulum(), System) and isinstance(Puppet(), System)
    assert {"pendulum", "puppet"} <= set(systems.names())
    with pytest.raises(ValueError, match="unknown system"):
        systems.train_entry("cloth")


# --------------------------------------------------------------------------- claims
def test_claim_records_round_trip_and_refuse_nonsense():
    c = Claim("x is y", True, "1 < 2", "executed/00")
    assert c.verdict == "reproduced" and Claim.from_dict(c.to_dict()) == c
    assert Claim("x", None, "n").verdict == "undecided"
    assert Claim("x", False, "n", status="measured").verdict == "measured"
    assert cl.with_note([c], " (model at epoch 1 of 2)")[0].verdict == "reproduced (model at epoch 1 of 2)"
    assert cl.training_note(5, 5) == "" and cl.with_note([c], "") == [c]
    assert "| x is y | reproduced | 1 < 2 |" in cl.claims_table([c])
    with pytest.raises(ValueError):
        Claim("", True, "n")
    with pytest.raises(ValueError):
        Claim("x", 1, "n")


def test_chapter_claims_decide_at_their_thresholds():
    pend = {"mesh_peak_m": {"median": cl.MESH_PEAK_M * 0.99}, "pend_peak_rad": {"median": 1.0},
            "pca_rmse": {"3": 0.01}, "pca3_over_floor": 1.0, "variant": "paper"}
    assert cl.reducibility_claim(pend).reproduced
    assert not cl.reducibility_claim({**pend, "mesh_peak_m": {"median": cl.MESH_PEAK_M * 1.01}}).reproduced
    tr = {"residual_angle_deg": {"0": {"median_deg": 30.0}, "3000": {"median_deg": 4.9}},
          "epochs_reached": 3000, "epochs_planned": 3000}
    assert cl.residual_angle_claim(tr).verdict == "reproduced"
    tr["residual_angle_deg"]["3000"]["median_deg"] = 10.0
    assert cl.residual_angle_claim(tr).verdict.startswith("not reproduced: the residual shrinks")
    tr["epochs_reached"] = 1000
    assert cl.residual_angle_claim(tr).verdict.endswith("(training at epoch 1000 of 3000)")
    med = {"rolnn": 0.1, "rolnn_designed": 0.3, "linear_intrusive": 0.01, "pd": 0.2}
    settle = {"rolnn": 2.0, "rolnn_designed": math.inf, "linear_intrusive": 0.5, "pd": 1.0}
    reg = cl.regulation_claims(med, settle, lambda name, x, unit="": f"{x:.3g}{unit}")
    assert [c.reproduced for c in reg] == [True, False, True, True]
    avg = {"rolnn": 1.0, "rolnn_designed": 3.0, "hybrid": 0.5, "linear_intrusive": 0.2, "pd": 2.0}
    trk = cl.tracking_claims(avg, 1.0 * cl.PROJECTED_WITHIN * 1.01, 0, 10, lambda name, x: f"{x:.3g}")
    assert [c.reproduced for c in trk] == [True, False, False, False]


def test_puppet_claims_on_a_summary():
    def entry(initial, final, u, mis_final, diverged=False):
        c = {"initial_mm": initial, "final_mm": None if diverged else final, "final_abs_u": None if diverged else u,
             "diverged": diverged}
        return {"controllers": {"rolnn": c, "replay_miscalibrated": {"final_mm": mis_final, "diverged": False}}}

    good = [entry(50.0, 0.19 * 50, 0.01, 20.0), entry(40.0, 1.0, 0.04, 5.0)]
    assert [c.reproduced for c in cl.puppet_regulation_claims(good)] == [True, True, True]
    bad = [entry(50.0, 0.21 * 50, 0.06, 5.0), entry(40.0, 0, 0, 5.0, diverged=True)]
    claims = cl.puppet_regulation_claims(bad)
    assert [c.reproduced for c in claims] == [False, False, False] and "diverged" in claims[0].numbers
    stalled = [entry(50.0, 45.0, 0.001, 5.0), entry(40.0, 1.0, 0.01, 5.0)]  # u small, but short of reference 1
    u_claim = cl.puppet_regulation_claims(stalled)[1]
    assert u_claim.reproduced is False and u_claim.numbers == "0.001 (not at the target: 45.0 mm away); 0.010"
    reg, big_u, _ = cl.puppet_regulation_claims([entry(50.0, 5.0, 0.07, 5.0), entry(40.0, 20.0, 0.01, 5.0)])
    assert reg.numbers == "50 -> 5.0 mm (reached); 40 -> 20.0 mm"
    assert big_u.numbers == "0.070 (at the target, too large); 0.010 (not at the target: 20.0 mm away)"


# --------------------------------------------------------------------------- the puppet chapter's procedure
TINY = dataclasses.replace(QUICK_PUPPET_REGULATION, n_candidates=1, pulse_seconds=(0.3, 0.5), settle=0.6,
                           duration=0.6)


@pytest.fixture(scope="module")
def puppet() -> Puppet:
    return Puppet()


@pytest.fixture(scope="module")
def puppet_model():
    return load_pretrained("puppet", "best-available")


def test_gain_scale_is_chosen_on_validation_references(puppet, puppet_model):
    q_train = np.asarray(puppet.observe_state(*puppet.initial_state())[0])[None]
    k, sweep = ex.choose_gain_scale(puppet, puppet_model, q_train, TINY, (0.3, 1.0))
    assert set(sweep) == {0.3, 1.0} and k in sweep
    finite = {kk: v["median_final_mm"] for kk, v in sweep.items() if v["median_final_mm"] is not None}
    assert k == min(finite, key=finite.get) and ex.chosen_on_validation(k, sweep)
    assert all(len(v["final_mm"]) == TINY.n_references for v in sweep.values())
    assert "| 0.3 |" in pr.gain_sweep_table(sweep)
    assert "edge of the grid" not in pr.gain_sweep_table(sweep, k) and ex.at_grid_edge(k, sweep)  # 2 scales: both edges
    assert "edge: the best k may lie" in pr.gain_sweep_table(sweep, k)
    three = {0.1: {"final_mm": [1.0]}, 1.0: {"final_mm": [2.0]}, 3.0: {"final_mm": [3.0]}}
    assert "lower edge: the best k may lie below it" in pr.gain_sweep_table(three, 0.1)
    assert "only point" in pr.gain_sweep_table({1.0: {"final_mm": [2.0]}}, 1.0)
    assert "upper edge: the best k may lie beyond it" in pr.gain_sweep_table(three, 3.0)
    assert "inside the grid" in pr.gain_sweep_table(three, 1.0)
    assert not ex.at_grid_edge(1.0, {0.3: {}, 1.0: {}, 3.0: {}}) and ex.at_grid_edge(3.0, {0.3: {}, 1.0: {}, 3.0: {}})
    k0, sweep0 = ex.choose_gain_scale(puppet, puppet_model, q_train, TINY, ())
    assert k0 == PUPPET_KD_FULL and sweep0 == {} and not ex.chosen_on_validation(k0, sweep0)


def test_model_checks_and_snapshot_scan(puppet, puppet_model):
    from rolnn.core.checkpoints import available_snapshots, best_snapshot, snapshot_epoch

    targets = ex.reachable_references(puppet, TINY)
    record, act, pred = pc.model_checks(puppet, puppet_model, targets, TINY)
    a = record["actuation"]
    assert np.shape(a["cos"]) == (1 + len(targets), 6) and a["start_labels"][0] == "initial pose"
    assert act["runs"]["q"].shape[:2] == (1 + len(targets), 7)  # u = 0 and the 6 step commands, per start
    assert record["prediction"]["seconds"] == TINY.settle and pred["error_mm"].shape[0] == len(targets)
    assert "Step responses" in pr.model_checks_text(record)
    snap, epoch = best_snapshot("puppet")
    early = sorted(available_snapshots("puppet"), key=lambda s: snapshot_epoch("puppet", s))[:2]
    data = SimpleNamespace(q_rec=act["runs"]["q"][:, 0], qd_rec=act["runs"]["qd"][:, 0])  # the u = 0 runs as data
    rows = pc.snapshot_scan("puppet", snap, epoch, puppet_model, act["runs"], data, snapshots=early)
    assert [r["epoch"] for r in rows] == sorted(snapshot_epoch("puppet", s) for s in early)
    assert all("median_cos" in r or "diverged" in r for r in rows)
    assert "| snapshot |" in pr.snapshot_table(rows)


def test_pendulum_training_entry_runs_and_resumes_at_a_tiny_scale(tmp_path):
    """train_pendulum (the chapter's continue_training branch, ``make train``) on the quick data set: a fresh run,
    then a resume to more epochs that continues the same log."""
    from rolnn.core.training import TrainSettings
    from rolnn.systems.pendulum.training import train_pendulum

    s = TrainSettings(n_windows=40, epochs=2, snapshots=(), checkpoint_every=1, batch_size=20)
    _, log = train_pendulum(tmp_path / "run", s, scale=QUICK_SCALE, progress=False)
    assert [e["epoch"] for e in log] == [0, 1, 2] and (tmp_path / "run" / "final.pt").is_file()
    _, log3 = train_pendulum(tmp_path / "run", dataclasses.replace(s, epochs=3), scale=QUICK_SCALE, progress=False)
    assert [e["epoch"] for e in log3] == [0, 1, 2, 3] and log3[:3] == log
    with pytest.raises(ValueError, match="other settings"):
        train_pendulum(tmp_path / "run", dataclasses.replace(s, lr_ae=1e-3), scale=QUICK_SCALE, progress=False)


def test_the_stored_gain_scale_is_the_recomputed_one(puppet, puppet_model, monkeypatch, tmp_path):
    """rolnn.core.choices: the chapter's gain choice is stored with the model; read back, it equals a recomputation
    (here at tiny settings; `make revalidate` recomputes the paper-scale ones)."""
    monkeypatch.setenv("ROLNN_CHOICES", str(tmp_path))
    q_train = np.asarray(puppet.observe_state(*puppet.initial_state())[0])[None]
    stored = ps.stored_gain_scale(puppet, puppet_model, q_train, TINY, (0.3, 1.0))
    assert (tmp_path / "puppet_gain_scale.json").is_file()
    again = ps.stored_gain_scale(puppet, puppet_model, q_train, TINY, (0.3, 1.0))  # read back, not recomputed
    assert stored == again == ex.choose_gain_scale(puppet, puppet_model, q_train, TINY, (0.3, 1.0))
    assert ps.stored_gain_scale(puppet, puppet_model, q_train, TINY, ()) == (PUPPET_KD_FULL, {})  # nothing stored
    assert len(json.loads((tmp_path / "puppet_gain_scale.json").read_text())) == 1


def test_a_chapter_set_up_resolves_its_variant_once_and_loads_each_data_set_once(monkeypatch):
    """Issue 32.2: a chapter's set-up holds its system, model and scale, and reads each data set once however often
    the experiments ask (the tracking circles' joint and latent boxes share the paper-scale training set)."""
    from rolnn.systems.pendulum import setup as st
    from rolnn.systems.pendulum.config import QUICK_SCALE, TRAIN_SET

    asked = []
    real = st.generate_dataset
    monkeypatch.setattr(st, "generate_dataset", lambda s, p, progress: asked.append(s) or real(s, p, progress=progress))
    setup = st.PendulumSetup.load("paper", quick=True)
    assert setup.system.variant == "paper" and setup.scale is QUICK_SCALE and setup.epoch > 0
    assert setup.train is setup.train and setup.q_train.shape[-1] == 15
    assert setup.joint_box is setup.joint_box and setup.latent_box is setup.latent_box
    assert asked == [QUICK_SCALE.train_set, TRAIN_SET]
    given = st.PendulumSetup.of(setup.system, setup.model, QUICK_SCALE, train=setup.train)
    assert given.train is setup.train and given.variant == "paper"
    with pytest.raises(ValueError, match="variant"):
        st.PendulumSetup.load("nosuch")


def test_the_puppet_set_up_loads_the_committed_model_and_its_log_once():
    from rolnn.systems.puppet.setup import PuppetSetup

    setup = PuppetSetup.load(quick=True)
    assert setup.scale.quick and setup.puppet.n == 351 and setup.model.n == 351
    assert setup.log[-1]["epoch"] == setup.epoch and setup.train_settings["epochs"] >= setup.epoch
    assert setup.data is setup.data and setup.data.q_rec.shape[0] == len(range(0, 18, setup.scale.combos_every))


def test_chapters_register_their_results_checks_and_needs_from_their_folders():
    """Issue 32.6: the registry finds each system's chapters (no central list), refuses a chapter without a check
    for one of its results and a second, different registration of a notebook; the notebook runner and the claims
    page read it."""
    import importlib.util

    from rolnn.chapters import Chapter, all_chapters, register

    chapters = all_chapters()
    assert list(chapters) == sorted(chapters) and "06_puppet" in chapters and "07_your_own_system" in chapters
    assert chapters["06_puppet"].results == ("puppet", "puppet_ablations")
    with pytest.raises(ValueError, match="no check"):
        Chapter("99_x", ("x",), {})
    with pytest.raises(ValueError, match="twice"):
        register(Chapter("03_regulation", ("regulation",), {"regulation": lambda r: None}))
    from rolnn.paths import project_root

    spec = importlib.util.spec_from_file_location("make_claims", project_root() / "tools" / "make_claims.py")
    make_claims = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_claims)
    assert make_claims.CHAPTERS == tuple(n for ch in chapters.values() for n in ch.results)
    from rolnn import warmup

    assert {p for ch in chapters.values() for p in ch.warm_up} <= set(warmup.PARTS)
    with pytest.raises(ValueError, match="unknown warm-up part"):
        warmup.build("nosuch")


def test_the_paper_scale_warm_up_compiles_the_evaluation_paths_and_a_quick_one_the_training_too(monkeypatch):
    """At paper scale no chapter trains (chapter 07's run is published): the kernel parts compile the float64
    rollouts without gradients; a quick build, which trains, compiles the losses and their adjoints as well."""
    from rolnn import warmup

    calls = []
    monkeypatch.setattr(warmup, "_losses", lambda fused: calls.append(("losses", fused)))
    monkeypatch.setattr(warmup, "_rollouts", lambda fused: calls.append(("rollouts", fused)))
    for part in ("fused_kernels", "stagewise_kernels"):
        warmup.build(part)
        warmup.build(part, quick=True)
    assert calls == [("rollouts", True), ("losses", True), ("rollouts", False), ("losses", False)]
