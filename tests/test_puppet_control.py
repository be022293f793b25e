"""The puppet regulation experiment: references, the learned-actuation lift, baselines, rendering."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rolnn.control import ConstantReference, UnderactuatedLatentPDPlus, numpy_mlp
from rolnn.core.lagrangian import ActuationNet
from rolnn.core.model import ROLNN, ModelConfig, load_pretrained
from rolnn.evaluation import displacement_agreement, latent_term_scales, open_loop_prediction
from rolnn.systems.puppet.checks import STEP_LABELS, actuation_check, prediction_check, step_commands
from rolnn.systems.puppet.config import PUPPET_KP_OVER_KD, QUICK_PUPPET_REGULATION
from rolnn.systems.puppet.experiments import (
    CONTROLLERS,
    Pulse,
    latent_gains,
    make_puppet_controller,
    mean_keypoint_distance,
    reachable_references,
    regulation_summary,
    run_puppet_regulation,
    time_to_fraction,
)
from rolnn.systems.puppet.render import render_states
from rolnn.systems.puppet.scene import Puppet

TINY = dataclasses.replace(QUICK_PUPPET_REGULATION, n_candidates=2, settle=3.0, duration=0.6)


@pytest.fixture(scope="module")
def puppet() -> Puppet:
    return Puppet()


@pytest.fixture(scope="module")
def model():
    return load_pretrained("puppet", "best-available")


@pytest.fixture(scope="module")
def targets(puppet):
    return reachable_references(puppet, TINY)


def test_mean_keypoint_distance_known_answer():
    q_ref = np.zeros(351)
    q = np.tile([0.003, 0.004, 0.0], 117)  # every point moved by 5 mm
    assert mean_keypoint_distance(q, q_ref) == pytest.approx(5.0)
    assert mean_keypoint_distance(np.stack([q, 2 * q]), q_ref) == pytest.approx([5.0, 10.0])


def test_time_to_fraction():
    t = np.linspace(0, 1, 11)
    assert time_to_fraction(t, 10 * (1 - t)) == pytest.approx(0.8)
    assert time_to_fraction(t, np.full(11, 3.0)) is None


def test_numpy_actuation_equals_torch(rng):
    net = ActuationNet(12, 3, hidden=(8, 8)).double()
    f = numpy_mlp(net.net)
    q = rng.standard_normal(12)
    with torch.no_grad():
        expect = net(torch.tensor(q)[None])[0].numpy()
    np.testing.assert_allclose(f(q).reshape(12, 3), expect, rtol=1e-12, atol=1e-12)


def test_references_are_rest_states_sorted_far_first(puppet, targets):
    assert len(targets) == TINY.n_references
    q0, _ = puppet.observe_state(*puppet.initial_state())
    for x in targets:
        assert x.q.shape == (351,) and x.qpos.shape == (puppet.mj_model.nq,)
        assert x.distance_mm == pytest.approx(float(mean_keypoint_distance(x.q, q0)))
        assert x.distance_mm > 5.0  # the command moved the puppet
    d = [x.distance_mm for x in targets]
    assert d == sorted(d, reverse=True)
    # the state observed from qpos is the one the simulation reports
    tr = puppet.simulate(lambda t, q, qd: np.zeros(3), 0.004, record_qpos=True)
    q_obs, _ = puppet.observe_state(tr.meta["qpos"][0], tr.meta["qvel"][0])
    np.testing.assert_allclose(q_obs, tr.q[0], atol=1e-12)


def test_exact_replay_reaches_the_reference_and_zero_input_stays(puppet, targets):
    """The simulation is deterministic: the exact replay is an oracle, u = 0 does not move."""
    x = targets[0]
    tr = puppet.simulate(x.command, TINY.settle, record_every=50, record_qpos=True)
    q_end, _ = puppet.observe_state(tr.meta["qpos"][-1], tr.meta["qvel"][-1])
    np.testing.assert_allclose(q_end, x.q, rtol=0, atol=1e-12)
    still = puppet.simulate(make_puppet_controller("zero", None, x, (None, None), TINY), 0.5, record_every=50)
    assert mean_keypoint_distance(still.q[-1], still.q[0]) < 1.0


def test_latent_gains_are_positive_and_follow_the_axes(model):
    from rolnn.control import pullback_gains
    from rolnn.systems.puppet.data import generate_puppet_dataset

    q = generate_puppet_dataset(duration=2.0, combos=[(0, 1)], progress=False).q_rec.reshape(-1, 351)
    kp, kd = latent_gains(model, q, 1.0)
    assert kd.shape == (6,) and np.all(kd > 0)
    np.testing.assert_allclose(kd, np.diagonal(np.median(pullback_gains(model, q, np.eye(351)), axis=0)))
    np.testing.assert_allclose(kp, PUPPET_KP_OVER_KD * kd)
    kp2, kd2 = latent_gains(model, q, 2.0)
    np.testing.assert_allclose(kd2, 2 * kd, rtol=1e-12)  # linear in the full-order gain
    with pytest.raises(ValueError, match="positive"):
        latent_gains(model, q, -1.0)


def test_regulation_smoke_run(puppet, model, targets):
    gains = (np.full(6, 1.0), np.full(6, 0.1))
    res = run_puppet_regulation(puppet, model, targets, gains, TINY, progress=False)
    summary = regulation_summary(res, final_window=0.1)
    assert len(summary) == len(targets)
    for e in summary:
        assert set(e["controllers"]) == set(CONTROLLERS)
        for c in e["controllers"].values():
            assert not c["diverged"]
            assert c["final_mm"] >= 0 and c["final_abs_u"] >= 0
        z = e["controllers"]["zero"]
        assert z["initial_mm"] == pytest.approx(e["distance_from_initial_mm"], rel=1e-6)
    run = res.runs[0]["rolnn"]
    assert run.traj.tau.shape == (len(run.traj.t), 3) and np.isfinite(run.traj.tau).all()
    assert run.traj.meta["qpos"].shape == (len(run.traj.t) + 1, puppet.mj_model.nq)
    with pytest.raises(ValueError, match="unknown controller"):
        make_puppet_controller("nope", model, targets[0], gains, TINY)


def test_speed_limit_and_bad_settings(model, targets):
    ref = ConstantReference(targets[0].q)
    strong = UnderactuatedLatentPDPlus(model, np.full(6, 1e4), np.full(6, 1e3), ref, u_max=0.5)
    q0 = np.asarray(targets[0].q) + 0.01
    u = strong(0.0, q0, np.zeros(351))
    assert np.linalg.norm(u) == pytest.approx(0.5) and strong.saturated == 1
    free = UnderactuatedLatentPDPlus(model, np.full(6, 1e4), np.full(6, 1e3), ref)
    np.testing.assert_allclose(u, 0.5 * free(0.0, q0, np.zeros(351)) / np.linalg.norm(free(0.0, q0, np.zeros(351))))
    with pytest.raises(ValueError, match="u_max"):
        UnderactuatedLatentPDPlus(model, np.ones(6), np.ones(6), ref, u_max=-1.0)
    with pytest.raises(ValueError, match="n = 351"):
        UnderactuatedLatentPDPlus(model, np.ones(6), np.ones(6), ConstantReference(np.zeros(15)))


def test_controller_fast_path_matches_torch(model, targets, rng):
    ref = ConstantReference(targets[0].q)
    kp, kd = np.linspace(0.5, 2, 6), np.linspace(0.05, 0.2, 6)
    fast = UnderactuatedLatentPDPlus(model, kp, kd, ref)
    slow = UnderactuatedLatentPDPlus(model, kp, kd, ref, backend="torch")
    q = targets[0].q + 0.005 * rng.standard_normal(351)
    qd = 0.02 * rng.standard_normal(351)
    np.testing.assert_allclose(fast(0.0, q, qd), slow(0.0, q, qd), rtol=1e-9, atol=1e-10)


def test_initial_state_is_validated(puppet):
    with pytest.raises(ValueError, match="initial must be"):
        puppet.simulate(lambda t, q, qd: np.zeros(3), 0.01, initial=(np.zeros(3), np.zeros(3)))


def test_rendering_gives_frames_or_a_reason(puppet):
    from rolnn.systems.puppet import render

    qpos, _ = puppet.initial_state()
    frames, why = render_states(np.stack([qpos, qpos]), width=64, height=48)
    if frames is None:  # a machine without EGL and OSMesa: the reason names the backends tried
        assert "egl" in why and "osmesa" in why
    else:
        assert frames.images.shape == (2, 48, 64, 3) and frames.images.dtype == np.uint8
        assert frames.images.max() > 0  # something is drawn
        np.testing.assert_array_equal(frames.images[0], frames.images[1])  # same state, same frame
        # the child that drew them stays up for the next call (a fresh one costs ~4 s): the same frame, another
        # size, another camera, from the same process
        child = render._CHILDREN[frames.backend]
        again, _ = render_states(qpos[None], width=64, height=48)
        other, _ = render_states(qpos[None], width=32, height=24, camera={"azimuth": 0.0})
        assert render._CHILDREN[frames.backend] is child and child.proc.poll() is None
        np.testing.assert_array_equal(again.images[0], frames.images[0])
        assert other.images.shape == (1, 24, 32, 3)
    none, why = render_states(qpos[None], backends=("not-a-backend",))
    assert "not-a-backend" not in render._CHILDREN  # a failed backend's child is not kept
    assert none is None and "not-a-backend" in why
    with pytest.raises(ValueError, match="qpos"):
        render_states(qpos)
    assert isinstance(Pulse(np.array([1.0, 0, 0]), 0.5, 1.0)(0.5, None, None), np.ndarray)


def test_physics_needs_no_gl():
    """The scene builds, simulates and observes with OpenGL switched off (MUJOCO_GL=disable)."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np\nfrom rolnn.systems.puppet.scene import Puppet, command\n"
            "tr = Puppet().simulate(command(0, 1), 0.05)\nassert np.isfinite(tr.q).all() and tr.q.shape[1] == 351\n")
    env = {**os.environ, "MUJOCO_GL": "disable"}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_regulation_settings_are_validated():
    with pytest.raises(ValueError, match="n_references"):
        dataclasses.replace(TINY, n_references=5, n_candidates=2)
    with pytest.raises(ValueError, match="duration"):
        dataclasses.replace(TINY, duration=0.0)
    with pytest.raises(ValueError, match="pulses must end"):
        dataclasses.replace(TINY, pulse_seconds=(1.0, 9.0), settle=3.0)


def test_divergence_is_detected_not_reset(puppet):
    """MuJoCo resets a diverging state by default; the simulation must raise instead of going on."""
    with pytest.raises(FloatingPointError, match="diverged"):
        puppet.simulate(lambda t, q, qd: np.array([1e5, -1e5, 1e5]), 0.1)


@pytest.fixture(scope="module")
def tiny_actuated():
    cfg = ModelConfig(dims=(12, 8, 3), hidden=(8,), n_inputs=3, actuation_hidden=(8,), seed=4)
    return ROLNN.from_config(cfg, dtype=torch.float64)


def test_open_loop_prediction_of_the_model_itself(tiny_actuated, rng):
    """Known answer: runs generated by the model (latent rollout lifted by phi) are predicted exactly, since
    rho o phi = id; the responses then agree with cosine 1 and ratio 1."""
    m = tiny_actuated
    z0, zd0 = torch.tensor(0.3 * rng.standard_normal((3, 3))), torch.tensor(0.3 * rng.standard_normal((3, 3)))
    u = torch.tensor(rng.standard_normal((3, 20, 3)))
    with torch.no_grad():
        zs, zds = m.rollout(z0, zd0, u[:, :19], 0.01, hold="latent")
        q, qd = m.lift(zs.reshape(-1, 3), zds.reshape(-1, 3))
    q, qd = q.numpy().reshape(3, 20, 12), qd.numpy().reshape(3, 20, 12)
    pred = open_loop_prediction(m, q, qd, u.numpy(), 0.01)
    assert pred["q_pred"].shape == (3, 20, 12) and pred["z_pred"].shape == (3, 20, 3)
    np.testing.assert_allclose(pred["q_pred"], q, atol=1e-9)
    np.testing.assert_allclose(pred["z_true"], zs.numpy(), atol=1e-9)
    agree = displacement_agreement(pred["z_true"][:, -1] - pred["z_true"][:, 0],
                                   pred["z_pred"][:, -1] - pred["z_pred"][:, 0])
    np.testing.assert_allclose(agree["cos"], 1.0, atol=1e-9)
    np.testing.assert_allclose(agree["ratio"], 1.0, atol=1e-7)
    # the same runs under other inputs are not predicted
    other = open_loop_prediction(m, q, qd, -u.numpy(), 0.01)
    assert np.abs(other["q_pred"][:, -1] - q[:, -1]).max() > 1e-3


def test_open_loop_prediction_rejects_bad_input(tiny_actuated):
    q = np.zeros((2, 5, 12))
    with pytest.raises(ValueError, match="u must have shape"):
        open_loop_prediction(tiny_actuated, q, q, np.zeros((2, 5, 12)), 0.01)  # forces, not inputs
    with pytest.raises(ValueError, match="q, qd must have shape"):
        open_loop_prediction(tiny_actuated, q[..., :6], q[..., :6], np.zeros((2, 5, 3)), 0.01)
    bad = q.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        open_loop_prediction(tiny_actuated, bad, q, np.zeros((2, 4, 3)), 0.01)
    with pytest.raises(ValueError, match="dt"):
        open_loop_prediction(tiny_actuated, q, q, np.zeros((2, 4, 3)), 0.0)


def test_displacement_agreement_known_answers():
    true = np.tile([1.0, 0.0, 0.0], (5, 1))
    pred = np.array([[2.0, 0, 0], [-1.0, 0, 0], [0, 3.0, 0], [1.0, 1.0, 0], [0, 0, 0]])
    out = displacement_agreement(true, pred)
    np.testing.assert_allclose(out["cos"][:4], [1.0, -1.0, 0.0, 1 / np.sqrt(2)], atol=1e-12)
    np.testing.assert_allclose(out["ratio"], [2.0, 1.0, 3.0, np.sqrt(2), 0.0], atol=1e-12)
    assert np.isnan(out["cos"][4])  # a zero prediction has no direction
    assert np.isnan(displacement_agreement(np.zeros((1, 3)), np.ones((1, 3)))["ratio"][0])
    with pytest.raises(ValueError, match="same shape"):
        displacement_agreement(true, pred[:2])


def test_open_loop_prediction_reports_divergence(tiny_actuated):
    q = np.zeros((1, 4, 12))
    with pytest.raises(FloatingPointError, match="diverged"):
        open_loop_prediction(tiny_actuated, q, q, np.full((1, 3, 3), 1e300), 0.01)


def test_open_loop_prediction_records_a_diverged_run(tiny_actuated, rng):
    """diverged="record": a run whose input blows up from step 7 (acting on [t_7, t_8)) is inf from sample 8 on,
    equal to the undisturbed prediction before it (to round-off: it is rolled out alone); the other runs are
    bitwise those of the batch without it. The default still raises, with the step."""
    m = tiny_actuated
    z0, zd0 = torch.tensor(0.3 * rng.standard_normal((3, 3))), torch.tensor(0.3 * rng.standard_normal((3, 3)))
    u = rng.standard_normal((3, 20, 3))
    with torch.no_grad():
        zs, zds = m.rollout(z0, zd0, torch.tensor(u[:, :19]), 0.01, hold="latent")
        q, qd = m.lift(zs.reshape(-1, 3), zds.reshape(-1, 3))
    q, qd = q.numpy().reshape(3, 20, 12), qd.numpy().reshape(3, 20, 12)
    ref = open_loop_prediction(m, q, qd, u, 0.01, diverged="record")
    np.testing.assert_array_equal(ref["diverged_step"], [-1, -1, -1])
    bad = u.copy()
    bad[1, 7:] = 1e300
    with pytest.raises(FloatingPointError, match="step 8 of 19"):
        open_loop_prediction(m, q, qd, bad, 0.01)
    got = open_loop_prediction(m, q, qd, bad, 0.01, diverged="record")
    np.testing.assert_array_equal(got["diverged_step"], [-1, 8, -1])
    for key in ("q_pred", "z_pred", "zd_pred"):
        assert np.all(np.isinf(got[key][1, 8:])) and np.all(np.isfinite(got[key][1, :8]))
        np.testing.assert_array_equal(got[key][[0, 2]], ref[key][[0, 2]])
    np.testing.assert_allclose(got["q_pred"][1, :8], ref["q_pred"][1, :8], atol=1e-12)
    # the error against the truth is inf from there (the book's rule: a diverged run is infinitely bad)
    err = np.linalg.norm(got["q_pred"] - q, axis=-1)
    assert np.all(np.isinf(err[1, 8:])) and np.all(np.isfinite(err[[0, 2]]))
    with pytest.raises(ValueError, match="diverged must be"):
        open_loop_prediction(m, q, qd, u, 0.01, diverged="ignore")


def test_prediction_record_and_text_of_a_diverged_pulse():
    from rolnn.evaluation.claims import prediction_text
    from rolnn.systems.puppet.checks import prediction_record
    from rolnn.systems.puppet.report import diverged_text

    pred = {"horizons_s": np.array([1.0, 3.0]), "error_mm": np.array([[5.0, 7.0], [6.0, np.inf]]),
            "motion_mm": np.array([[9.0, 9.5], [8.0, 8.5]]), "diverged_at_s": np.array([np.nan, 1.42])}
    rec = prediction_record(pred)
    assert rec["error_mm"] == [[5.0, 7.0], [6.0, None]] and rec["diverged_at_s"] == [None, 1.42]
    assert prediction_text(rec) == "7, diverged at 1.42 s" and prediction_text(rec, 0, " mm") == "5 mm, 6 mm"
    assert "reference 2 at t = 1.42 s" in diverged_text(rec) and diverged_text(prediction_record(
        {**pred, "error_mm": pred["error_mm"][:, :1], "diverged_at_s": np.full(2, np.nan)})) == ""
    assert prediction_text({"error_mm": [[4.0]], "motion_mm": [[1.0]]}) == "4"  # a record from before the key


class _ModelAsPuppet:
    """A stand-in 'simulation' whose truth is the tiny model itself, driven by S u: the actuation check must
    then find cosine 1 for the x commands, -1 for y (S flips them) and a ratio 2 for z (S halves them)."""

    S = np.diag([1.0, -1.0, 0.5])

    def __init__(self, model: ROLNN) -> None:
        self.model = model
        self.params = dataclasses.make_dataclass("P", [("timestep", float)])(0.002)

    def simulate(self, controller, duration, record_every=1, initial=None):
        from rolnn.systems.base import Trajectory

        steps = int(round(duration / self.params.timestep))
        u = np.stack([controller(k * self.params.timestep, None, None) for k in range(steps)])
        z0, zd0 = (torch.tensor(x)[None] for x in initial)
        with torch.no_grad():
            zs, zds = self.model.rollout(z0, zd0, torch.tensor(u @ self.S.T)[None, : steps - 1],
                                         self.params.timestep, hold="latent")
            q, qd = self.model.lift(zs[0], zds[0])
        return Trajectory(t=np.arange(steps) * self.params.timestep, q=q.numpy(), qd=qd.numpy(),
                          qdd=np.zeros_like(q.numpy()), tau=u)


def test_actuation_check_known_answer(tiny_actuated, rng):
    starts = [(0.2 * rng.standard_normal(3), 0.1 * rng.standard_normal(3)) for _ in range(2)]
    chk = actuation_check(_ModelAsPuppet(tiny_actuated), tiny_actuated, starts, amplitude=0.5, seconds=0.1)
    assert chk["cos"].shape == chk["ratio"].shape == chk["effect_mm"].shape == (2, 6)
    for key in ("cos", "latent_cos"):
        np.testing.assert_allclose(chk[key][:, :2], 1.0, atol=1e-6)
        np.testing.assert_allclose(chk[key][:, 2:4], -1.0, atol=1e-3)  # to first order in u: S flips y
        np.testing.assert_allclose(chk[key][:, 4:], 1.0, atol=1e-3)
    np.testing.assert_allclose(chk["ratio"][:, :2], 1.0, atol=1e-6)
    np.testing.assert_allclose(chk["ratio"][:, 4:], 2.0, rtol=1e-2)  # the model's input is twice the truth's
    # the model is its own truth under u = 0: no excess drift
    np.testing.assert_allclose(chk["model_drift_mm"], chk["true_drift_mm"], rtol=1e-6)
    assert np.all(chk["effect_mm"] > 0)


def test_a_diverged_step_rollout_counts_as_the_worst_cosine(tiny_actuated, rng):
    """The book's rule for diverged runs in the step-response check: a cell whose rollout diverges (here the model is
    fed 1e300 from step 5) scores cosine -1 and ratio inf and is marked; a diverged u = 0 run loses its whole start
    (its effect has no reference); the other cells are those of the undisturbed check."""
    from rolnn.systems.puppet.checks import actuation_agreement, actuation_summary, step_response_runs

    starts = [(0.2 * rng.standard_normal(3), 0.1 * rng.standard_normal(3)) for _ in range(2)]
    runs = step_response_runs(_ModelAsPuppet(tiny_actuated), starts, amplitude=0.5, seconds=0.1)
    ref = actuation_agreement(tiny_actuated, runs)
    assert not ref["diverged"].any() and actuation_summary(ref)["n_diverged"] == 0
    runs["u"] = runs["u"].copy()
    runs["u"][1, 3, 5:] = 1e300  # start 1, the command "-y" (index 0 is u = 0)
    runs["u"][0, 0, 5:] = 1e300  # start 0, its u = 0 run
    got = actuation_agreement(tiny_actuated, runs)
    lost = np.zeros((2, 6), dtype=bool)
    lost[1, 2], lost[0] = True, True
    np.testing.assert_array_equal(got["diverged"], lost)
    assert np.all(got["cos"][lost] == -1) and np.all(got["latent_cos"][lost] == -1) and np.all(
        np.isinf(got["ratio"][lost]))
    np.testing.assert_allclose(got["cos"][~lost], ref["cos"][~lost], atol=1e-12)
    assert np.isinf(got["model_drift_mm"][0]) and got["model_drift_mm"][1] == pytest.approx(ref["model_drift_mm"][1])
    summary = actuation_summary(got)
    assert summary["n_diverged"] == 7 and summary["n_scored"] == 12
    assert summary["median_cos"] <= actuation_summary(ref)["median_cos"]


def test_step_commands():
    c = step_commands(0.5)
    assert c.shape == (6, 3) and len(STEP_LABELS) == 6
    np.testing.assert_allclose(c[0], [0.5, 0, 0])
    np.testing.assert_allclose(c[3], [0, -0.5, 0])
    np.testing.assert_allclose(c[::2] + c[1::2], 0.0)
    with pytest.raises(ValueError, match="amplitude"):
        step_commands(-1.0)


def test_actuation_and_prediction_checks(puppet, model, targets):
    starts = [puppet.initial_state(), (targets[0].qpos, targets[0].qvel)]
    chk = actuation_check(puppet, model, starts, amplitude=0.5, seconds=0.05)
    assert chk["cos"].shape == chk["latent_cos"].shape == chk["effect_mm"].shape == (2, 6)
    # at the settled pose only the head string, on the bar's yaw axis, is taut: a yaw does not move the puppet,
    # and its direction is not scored; every other command moves it
    no_effect = chk["effect_mm"] < 0.01
    np.testing.assert_array_equal(no_effect, [[False] * 4 + [True] * 2, [False] * 6])
    assert np.all(np.isnan(chk["cos"][no_effect])) and np.all(np.isnan(chk["ratio"][no_effect]))
    assert np.all(np.abs(chk["cos"][~no_effect]) <= 1.0) and np.all(chk["ratio"][~no_effect] > 0)
    assert chk["true_drift_mm"].shape == (2,) and chk["true_drift_mm"][0] < 0.5  # the settled pose stays
    pred = prediction_check(puppet, model, [targets[0].command, Pulse(np.array([1.0, 0, 0]), 0.0, 1.0)], 0.6,
                            horizons=(0.1, 0.5, 2.0))
    np.testing.assert_allclose(pred["horizons_s"], [0.1, 0.5])  # 2 s lies beyond the duration
    assert pred["error_mm"].shape == pred["motion_mm"].shape == (2, 2)
    assert np.all(np.isfinite(pred["error_mm"])) and np.all(pred["motion_mm"] >= 0)
    assert pred["motion_mm"][1].max() < 2.0  # u = 0 from the settled pose: the puppet stays (within 2 mm)
    assert pred["initial_error_mm"].shape == (2,)
    assert pred["error_curve_mm"].shape == pred["motion_curve_mm"].shape == (2, pred["t"].size)
    np.testing.assert_allclose(pred["error_curve_mm"][:, 0], pred["initial_error_mm"])
    with pytest.raises(ValueError, match="at least one"):
        actuation_check(puppet, model, [])


def test_latent_term_scales_known_answers(tiny_actuated, rng):
    m = tiny_actuated
    z = torch.tensor(0.3 * rng.standard_normal((5, 3)))
    with torch.no_grad():
        q, _ = m.lift(z, torch.zeros_like(z))
    out = latent_term_scales(m, q.numpy(), np.zeros((5, 12)))
    assert out["damping"] == 0.0 and out["coriolis"] == 0.0  # at rest only g and the input act
    with torch.no_grad():
        g = m.lnn.gravity(z)
        # the input force of a unit command along the top right singular vector of d phi^T B
        forces = torch.stack([m.input_force(z, e.expand(5, 3)) for e in torch.eye(3, dtype=torch.float64)], -1)
    assert out["potential"] == pytest.approx(float(torch.linalg.norm(g, dim=1).median()), rel=1e-9)
    top = torch.linalg.svdvals(forces)[:, 0]
    assert out["input_per_unit"] == pytest.approx(float(top.median()), rel=1e-9)
    moving = latent_term_scales(m, q.numpy(), rng.standard_normal((5, 12)))
    assert moving["damping"] > 0
    plain = ROLNN.from_config(ModelConfig(dims=(12, 8, 3), hidden=(8,), seed=1), dtype=torch.float64)
    assert "input_per_unit" not in latent_term_scales(plain, q.numpy(), np.zeros((5, 12)))
