"""Latent control: the RO-LNN PD+ law and its lift, references, IK, the fast path, and experiments."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rolnn.control import Diverged, HybridLatentPD, LatentPDPlus, TabulatedReference
from rolnn.core.latent import FastLatent, LatentTerms, TorchLatent, encode_reference
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.systems.pendulum.controllers import LinearIntrusive
from rolnn.systems.pendulum.tasks import (
    circle,
    dls_ik,
    ik_posture,
    observed_from_aug,
    sine_block,
    task_space_to_joints,
)


@pytest.fixture(scope="module")
def model() -> ROLNN:
    return ROLNN.from_config(ModelConfig(seed=5), dtype=torch.float64)


class ExactPendulumLatent:
    """An exact reduced model: z = the pendulum DoFs of h^-1(q) (a linear reduction in augmented coordinates,
    d rho = [I 0] dh^-1) with the analytic 3-link model as latent M, C, D, g."""

    def __init__(self, system) -> None:
        self.s = system

    def __call__(self, q, qd) -> LatentTerms:
        s = self.s
        a = s.h_inv(q)
        jinv = np.linalg.inv(s.dh(a))
        ad = jinv @ qd
        return LatentTerms(a[:3], jinv[:3], ad[:3], s.mass_matrix_aug(a)[:3, :3], s.coriolis_aug(a, ad)[:3, :3],
                           s.damping_aug(a)[:3, :3], s.gravity_aug(a)[:3])


def test_latent_pd_plus_with_exact_model_regulates(pendulum):
    a_d = np.r_[0.8, -0.4, 0.3, np.zeros(12)]
    n = 4000
    ref = TabulatedReference(1e-3, np.broadcast_to(pendulum.h(a_d), (n, 15)), np.zeros((n, 15)), np.zeros((n, 15)))
    exact = ExactPendulumLatent(pendulum)

    def latent_ref(t):
        return a_d[:3], np.zeros(3), np.zeros(3)

    ctrl = LatentPDPlus(ROLNN.from_config(ModelConfig(), dtype=torch.float64), (100.0, 100.0, 100.0),
                        (20.0, 20.0, 20.0), ref, latent=exact, latent_reference=latent_ref)
    traj = pendulum.simulate(ctrl, duration=4.0, initial=(pendulum.h(np.zeros(15)), np.zeros(15)))
    latent_err = np.linalg.norm(traj.q_aug[:, :3] - a_d[:3], axis=1)
    assert latent_err[0] > 0.5
    assert latent_err[-1] < 1e-3
    assert np.linalg.norm(traj.q[-1] - ref.q[-1]) < 1e-3  # the mesh, at rest, is not disturbed by the lift
    # the same law as the linear-intrusive baseline
    li = LinearIntrusive(pendulum, (100.0, 100.0, 100.0), (20.0, 20.0, 20.0), ref)
    q, qd = traj.q[500], traj.qd[500]
    np.testing.assert_allclose(ctrl(0.5, q, qd), li(0.5, q, qd), atol=1e-9)


def test_reference_encoding_matches_finite_differences(model, pendulum, rng):
    t = np.arange(400) * 1e-3
    amp, freq = rng.uniform(0.2, 0.6, 15), rng.uniform(0.3, 1.0, 15)
    a, ad, add = sine_block(t, amp * np.r_[np.ones(3), 0.02 * np.ones(12)], freq, rng.uniform(0, 6, 15))
    q, qd, qdd = observed_from_aug(pendulum, a, ad, add)
    z, zd, zdd = encode_reference(model, q, qd, qdd)
    dt = 1e-3
    np.testing.assert_allclose((z[2:] - z[:-2]) / (2 * dt), zd[1:-1], atol=1e-4 * np.abs(zd).max())
    np.testing.assert_allclose((zd[2:] - zd[:-2]) / (2 * dt), zdd[1:-1], atol=1e-3 * np.abs(zdd).max())


def test_lift_preserves_power_on_the_submanifold(model, rng):
    """tau_lifted . qd = tau_latent . zd when qd = d phi zd (rho o phi = id makes d rho d phi = I)."""
    with torch.no_grad():
        z = torch.as_tensor(rng.standard_normal((5, 3)))
        zd = rng.standard_normal((5, 3))
        q = model.decode(z).numpy()
        dphi = model.decoder_jacobian(z).numpy()
    fast = FastLatent(model)
    for i in range(5):
        qd = dphi[i] @ zd[i]
        lt = fast(q[i], qd)
        np.testing.assert_allclose(lt.zd, zd[i], atol=1e-10)
        tau_l = rng.standard_normal(3)
        assert (lt.drho.T @ tau_l) @ qd == pytest.approx(tau_l @ zd[i], rel=1e-10)


def test_fast_path_equals_reference(model, rng):
    fast, ref = FastLatent(model), TorchLatent(model)
    for _ in range(10):
        q, qd = rng.standard_normal(15), 2 * rng.standard_normal(15)
        a, b = fast(q, qd), ref(q, qd)
        for name in ("z", "drho", "zd", "M", "C", "D", "g"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-10 * max(1.0, np.abs(getattr(b,
                                       name)).max()), err_msg=name)
    refq = TabulatedReference(1e-3, rng.standard_normal((5, 15)), rng.standard_normal((5, 15)),
                              rng.standard_normal((5, 15)))
    c_fast = LatentPDPlus(model, (4.0, 5.0, 6.0), (1.0, 1.0, 1.0), refq, backend="fast")
    c_ref = LatentPDPlus(model, (4.0, 5.0, 6.0), (1.0, 1.0, 1.0), refq, backend="torch")
    h_fast = HybridLatentPD(model, np.ones(15), np.ones(15), refq)
    q, qd = rng.standard_normal(15), rng.standard_normal(15)
    np.testing.assert_allclose(c_fast(0.002, q, qd), c_ref(0.002, q, qd), atol=1e-10)
    tau_ff = c_fast.latent_torque(0.002, q, qd, feedback=False)[0]
    lt = c_fast.latent(q, qd)
    np.testing.assert_allclose(h_fast(0.002, q, qd), lt.drho.T @ tau_ff - (q - refq.q[2]) - (qd - refq.qd[2]),
                               atol=1e-10)


def test_ik_reaches_the_circle(pendulum):
    t = np.arange(300) * 1e-3
    x, xd, xdd = circle(t, np.array([0.8, -0.5]), 0.4, 1.0)
    q, qd, qdd = task_space_to_joints(pendulum, x, xd, xdd, q_init=np.array([1.0, 0.3, 0.3]))
    assert np.abs(pendulum.end_effector(q) - x).max() < 1e-6
    jac = pendulum.end_effector_jacobian(q)
    np.testing.assert_allclose((jac @ qd[..., None])[..., 0], xd, atol=1e-9)
    # a consistent reference: positions, velocities and accelerations are derivatives of each other
    np.testing.assert_allclose((q[2:] - q[:-2]) / 2e-3, qd[1:-1], atol=1e-5 * np.abs(qd).max())
    np.testing.assert_allclose((qd[2:] - qd[:-2]) / 2e-3, qdd[1:-1], atol=1e-4 * np.abs(qdd).max())
    # and the task-space acceleration is the paper's: J qdd = xdd - Jdot qd
    jdot = pendulum.end_effector_jacobian_dot(q, qd)
    np.testing.assert_allclose((jac @ qdd[..., None])[..., 0], xdd - (jdot @ qd[..., None])[..., 0], atol=1e-8)
    # the Jacobian derivative
    jd = pendulum.end_effector_jacobian_dot(q[100], qd[100])
    np.testing.assert_allclose(jd, (jac[101] - jac[99]) / 2e-3, atol=1e-3)
    q_far = dls_ik(pendulum, np.array([10.0, 0.0]), np.zeros(3))  # unreachable: best effort, no blow-up
    assert np.all(np.isfinite(q_far))


def test_ik_posture_is_wrapped_and_nearest_the_hanging_posture(pendulum):
    target = np.array([0.6, -0.4])
    q = ik_posture(pendulum, target)
    np.testing.assert_allclose(pendulum.end_effector(q), target, atol=1e-8)
    assert np.all(np.abs(q) <= np.pi)
    # no other solution found from many starts has a smaller norm (the tip is invariant to 2 pi turns)
    rng = np.random.default_rng(3)
    for q0 in rng.uniform(-np.pi, np.pi, (40, 3)):
        other = dls_ik(pendulum, target, q0, damping=1e-2, max_iter=500)
        other = (other + np.pi) % (2 * np.pi) - np.pi
        if np.linalg.norm(pendulum.end_effector(other) - target) < 1e-8:
            assert np.linalg.norm(q) <= np.linalg.norm(other) + 1e-6
    with pytest.raises(ValueError, match="in reach"):
        ik_posture(pendulum, np.array([5.0, 0.0]), n_starts=4)


def test_posture_term_keeps_the_ik_consistent_and_cyclic(pendulum):
    """The min-norm IK (the paper's J^+ xd) drifts on a closed path; the null-space posture term does not,
    and the reference stays exactly consistent (qd = dq/dt, qdd = dqd/dt, J qd = xd)."""
    f = 0.8
    t = np.arange(int(4 / f / 1e-3)) * 1e-3  # 4 periods
    x, xd, xdd = circle(t, np.array([0.58, -0.46]), 0.53, f)
    q0 = ik_posture(pendulum, x[0])
    period = int(round(1 / f / 1e-3))
    drift = {}
    for k0 in (0.0, 5.0):
        q, qd, qdd = task_space_to_joints(pendulum, x, xd, xdd, q_init=q0, posture_gain=k0)
        assert np.abs(pendulum.end_effector(q) - x).max() < 1e-6
        jac = pendulum.end_effector_jacobian(q)
        np.testing.assert_allclose((jac @ qd[..., None])[..., 0], xd, atol=1e-9)
        # this circle passes near a stretched arm (|qdd| up to 60 rad/s^2): central differences agree to
        # 2-4e-5 (qd) and 1e-4 (qdd) of the peak, the same with and without the posture term
        np.testing.assert_allclose((q[2:] - q[:-2]) / 2e-3, qd[1:-1], atol=1e-4 * np.abs(qd).max())
        np.testing.assert_allclose((qd[2:] - qd[:-2]) / 2e-3, qdd[1:-1], atol=3e-4 * np.abs(qdd).max())
        drift[k0] = float(np.abs(q[-1] - q[-1 - period]).max())  # joint change over the last full period
    assert drift[0.0] > 0.1  # measured 0.2-0.9 rad per period
    assert drift[5.0] < 1e-3
    with pytest.raises(ValueError, match="posture_gain"):
        task_space_to_joints(pendulum, x[:3], xd[:3], xdd[:3], q_init=q0, posture_gain=-1.0)


def test_tracking_circles_are_redrawn_until_inside_the_data(pendulum):
    from rolnn.systems.pendulum.config import CircleRanges
    from rolnn.systems.pendulum.problems import JointBox, reference_sampling_summary, tracking_problems

    box = JointBox(np.full(3, -2.5), np.full(3, 2.5), np.full(3, -4.0), np.full(3, 4.0))
    problems, circles = tracking_problems(4, 0, 400, pendulum, box=box)
    for (_, _, ref), c in zip(problems, circles, strict=True):
        a, ad = pendulum.h_inv(ref.q), None
        ad = np.linalg.solve(pendulum.dh(a), ref.qd[..., None])[..., 0]
        assert box.inside(a[:, :3], ad[:, :3]).all()
        assert c["rejected"] >= 0 and "joints" not in c
    summary = reference_sampling_summary(circles)
    assert summary["accepted"] == 4 and summary["rejected"] == sum(c["rejected"] for c in circles)
    assert summary["rejected_latent_box"] == 0  # no latent box given
    assert summary["rejected"] > 0  # 4 rad/s rules out the fast circles (tip speed up to 15 m/s)
    class FirstOutside:  # a latent box that rejects the first reference offered, accepts the rest
        calls = 0

        def fraction_outside(self, q, qd):
            FirstOutside.calls += 1
            return 1.0 if FirstOutside.calls == 1 else 0.0

    _, circles = tracking_problems(2, 0, 400, pendulum, box=box, latent_box=FirstOutside())
    summary = reference_sampling_summary(circles)
    assert [c["rejected_latent"] for c in circles] == [1, 0] and summary["rejected_latent_box"] == 1
    assert summary["rejected"] == summary["rejected_joint_range"] + 1
    tight = JointBox(np.full(3, -0.01), np.full(3, 0.01), np.full(3, -0.01), np.full(3, 0.01))
    ranges = CircleRanges(max_draws=3)
    with pytest.raises(RuntimeError, match="max_draws"):
        tracking_problems(1, 0, 50, pendulum, box=tight, ranges=ranges)


def test_latent_controller_input_checks(model):
    ref = TabulatedReference(1e-3, np.zeros((3, 15)), np.zeros((3, 15)), np.zeros((3, 15)))
    with pytest.raises(ValueError, match=r"gain Kp must have shape \(3,\)"):
        LatentPDPlus(model, np.ones(15), np.ones(3), ref)
    with pytest.raises(ValueError, match="positive definite"):
        LatentPDPlus(model, np.ones(3), -np.ones(3), ref)
    with pytest.raises(ValueError, match="backend"):
        LatentPDPlus(model, np.ones(3), np.ones(3), ref, backend="gpu")
    ctrl = LatentPDPlus(model, np.ones(3), np.ones(3), ref)
    with pytest.raises(Diverged, match="NaN/Inf state"):
        ctrl(0.0, np.full(15, np.nan), np.zeros(15))
    with pytest.raises(ValueError, match="shape"):
        ctrl(0.0, np.zeros(14), np.zeros(14))
    with pytest.raises(ValueError, match="share a shape"):
        TabulatedReference(1e-3, np.zeros((3, 15)), np.zeros((2, 15)), np.zeros((3, 15)))


@pytest.mark.slow
def test_quick_regulation_and_tracking_smoke(model):
    from rolnn.evaluation import error_statistics
    from rolnn.systems.pendulum.config import QUICK_SCALE, pendulum_params
    from rolnn.systems.pendulum.experiments import run_regulation, run_tracking
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    setup = PendulumSetup.of(AugmentedPendulum(pendulum_params("paper")), model, QUICK_SCALE)
    reg = run_regulation(setup, n_trials=2, duration=0.3, progress=False)
    assert set(reg.errors) == {"rolnn", "linear_intrusive", "pd"}
    assert reg.errors["pd"].shape == (2, 300) and reg.t.shape == (300,)
    assert np.all(np.isfinite(reg.errors["pd"]))
    trk = run_tracking(setup, n_trials=1, duration=0.3, progress=False)
    assert set(trk.errors) == {"rolnn", "hybrid", "linear_intrusive", "pd"}
    assert trk.errors["linear_intrusive"][0, 0] == pytest.approx(0.0, abs=1e-9)  # starts on the reference
    stats = error_statistics(trk.errors["pd"], trk.t)
    assert stats["final"]["q25"] <= stats["final"]["median"] <= stats["final"]["q75"]
    with pytest.raises(ValueError, match="unknown controllers"):
        run_regulation(setup, n_trials=1, duration=0.01, controllers=("mpc",), progress=False)


def test_underactuated_lift_with_hand_made_actuation(model, rng):
    from rolnn.control import UnderactuatedLatentPDPlus

    ref = TabulatedReference(1e-3, rng.standard_normal((5, 15)), np.zeros((5, 15)), np.zeros((5, 15)))
    b = np.zeros((15, 3))
    b[[0, 4, 9], [0, 1, 2]] = [2.0, 1.0, 0.5]  # each input drives one coordinate
    ctrl = UnderactuatedLatentPDPlus(model, np.ones(3), np.ones(3), ref, actuation=lambda q: b)
    q, qd = rng.standard_normal(15), rng.standard_normal(15)
    tau_l, lt = ctrl.latent_torque(0.0, q, qd)
    tau = lt.drho.T @ tau_l
    np.testing.assert_allclose(ctrl(0.0, q, qd), [tau[0] / 2.0, tau[4] / 1.0, tau[9] / 0.5], atol=1e-12)
    with pytest.raises(ValueError, match="no learned actuation"):
        UnderactuatedLatentPDPlus(model, np.ones(3), np.ones(3), ref)
    bad = UnderactuatedLatentPDPlus(model, np.ones(3), np.ones(3), ref, actuation=lambda q: np.zeros((14, 3)))
    with pytest.raises(ValueError, match=r"shape \(15, m\)"):
        bad(0.0, q, qd)


def test_compiled_ik_equals_its_numpy_form(pendulum):
    """The compiled IK (rolnn.systems.pendulum.ik_kernels) against the numpy transcription of the same steps,
    from the system's own end_effector and Jacobians: damped least squares, the wrapped least-norm posture and the
    warm-started path with the posture term, to round-off."""
    def dls_np(x_t, q, damping=1e-3, tol=1e-9, max_iter=200):
        q = np.array(q, dtype=float)
        for _ in range(max_iter):
            err = x_t - pendulum.end_effector(q)
            if np.linalg.norm(err) < tol:
                break
            j = pendulum.end_effector_jacobian(q)
            q = q + j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(2), err)
        return q

    target = np.array([0.7, -0.9])
    for q0 in np.random.default_rng(1).uniform(-np.pi, np.pi, (5, 3)):
        np.testing.assert_allclose(dls_ik(pendulum, target, q0, damping=1e-2, max_iter=500),
                                   dls_np(target, q0, damping=1e-2, max_iter=500), atol=1e-10)
    starts = np.vstack([np.zeros(3), np.random.default_rng(0).uniform(-np.pi, np.pi, (63, 3))])
    sols = [dls_np(target, (dls_np(target, s, 1e-2, 1e-9, 500) + np.pi) % (2 * np.pi) - np.pi) for s in starts]
    ok = [s for s in sols if np.linalg.norm(target - pendulum.end_effector(s)) < 1e-6]
    np.testing.assert_allclose(ik_posture(pendulum, target), min(ok, key=np.linalg.norm), atol=1e-10)
    t = np.arange(400) * 1e-3
    x, xd, xdd = circle(t, np.array([0.58, -0.46]), 0.53, 0.8)
    q0 = ik_posture(pendulum, x[0])
    q, qd, qdd = task_space_to_joints(pendulum, x, xd, xdd, q_init=q0, posture_gain=5.0)
    qk = q0
    for k in range(0, 400, 37):  # the numpy form of a step, from the kernel's own warm start
        if k > 0:
            qk = q[k - 1] + 1e-3 * qd[k - 1] + 0.5e-6 * qdd[k - 1]
        qk = dls_np(x[k], qk)
        j = pendulum.end_effector_jacobian(qk)
        gi = np.linalg.inv(j @ j.T)
        jp = j.T @ gi
        null = np.eye(3) - jp @ j
        qd_k = jp @ xd[k] - 5.0 * null @ qk
        jd = pendulum.end_effector_jacobian_dot(qk, qd_k)
        jp_dot = jd.T @ gi - jp @ (jd @ j.T + j @ jd.T) @ gi
        qdd_k = jp @ xdd[k] + jp_dot @ xd[k] - 5.0 * (null @ qd_k - (jp_dot @ j + jp @ jd) @ qk)
        np.testing.assert_allclose(q[k], qk, atol=1e-10)
        np.testing.assert_allclose(qd[k], qd_k, atol=1e-9)
        np.testing.assert_allclose(qdd[k], qdd_k, atol=1e-8)
    with pytest.raises(ValueError, match="shape"):
        task_space_to_joints(pendulum, x, xd[:-1], xdd, q_init=q0)
    with pytest.raises(ValueError, match="tip target"):
        dls_ik(pendulum, np.array([np.nan, 0.0]), q0)


@pytest.mark.parametrize("name", ["pd", "pd_plus", "rolnn", "hybrid", "linear_intrusive"])
def test_trials_stepped_together_equal_each_trial_alone(name, pendulum, model):
    """simulate_many (the experiments' batched closed loop) gives each trial the run simulate gives it alone, to
    round-off, and the same outcome where a loop diverges (one trial with absurd gains); a law that does not stack
    (a plain callable) is called trial by trial. FastLatent.batch equals the one-state terms."""
    from rolnn.control import CONTROLLERS, make_controller
    from rolnn.control.base import stack_controllers

    rng = np.random.default_rng(4)
    cls = CONTROLLERS[name]
    space = {"full": 15, "latent": model.d, "pendulum": 3}[cls.gain_space]
    trials, refs = [], []
    for _ in range(3):
        a = np.concatenate([rng.uniform(-0.3, 0.3, 3), np.zeros(12)])
        q0, qd0 = pendulum.from_aug(a, np.zeros(15))
        target = pendulum.from_aug(np.concatenate([rng.uniform(-0.5, 0.5, 3), np.zeros(12)]), np.zeros(15))[0]
        refs.append(TabulatedReference(1e-3, np.tile(target, (300, 1)), np.zeros((300, 15)), np.zeros((300, 15))))
        trials.append((q0, qd0))
    gains = [(np.full(space, 20.0), np.full(space, 4.0))] * 2 + [(np.full(space, 1e12), np.full(space, 1e12))]

    def build():
        return [make_controller(name, r, kp, kd, model=model, system=pendulum)
                for r, (kp, kd) in zip(refs, gains, strict=True)]

    assert stack_controllers(build()) is not None
    runs, why = pendulum.simulate_many(build(), 0.3, trials)
    for ctrl, trial, run, reason in zip(build(), trials, runs, why, strict=True):
        try:
            alone = pendulum.simulate(ctrl, 0.3, trial)
        except Diverged:
            alone = None
        assert (run is None) == (alone is None) == bool(reason)
        if run is not None:
            np.testing.assert_allclose(run.q, alone.q, rtol=0, atol=1e-11)
            np.testing.assert_allclose(run.tau, alone.tau, rtol=0, atol=1e-8 * np.abs(alone.tau).max())
    assert runs[0] is not None and runs[2] is None
    plain = [lambda t, q, qd, c=c: c(t, q, qd) for c in build()[:2]]
    assert stack_controllers(plain) is None
    runs_plain, _ = pendulum.simulate_many(plain, 0.3, trials[:2])
    np.testing.assert_allclose(runs_plain[1].q, runs[1].q, rtol=0, atol=1e-11)
    if name == "rolnn":
        fast = FastLatent(model)
        q = np.stack([r.q[0] for r in refs]) + 0.1 * rng.standard_normal((3, 15))
        qd = rng.standard_normal((3, 15))
        q[1, 0] = 1e4  # far outside the data: not ok, NaN terms
        lt, ok = fast.batch(q, qd)
        assert ok.tolist() == [True, False, True] and np.isnan(lt.M[1]).all()
        for i in (0, 2):
            one = fast(q[i], qd[i])
            for f in ("z", "drho", "zd", "M", "C", "D", "g"):
                np.testing.assert_allclose(getattr(lt, f)[i], getattr(one, f), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="initial states"):
        pendulum.simulate_many(build(), 0.3, trials[:2])
