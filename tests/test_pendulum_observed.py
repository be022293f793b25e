"""Observed-coordinate quantities: h, its derivatives, pushforwards, Christoffel structure, simulation."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_aug_state
from rolnn.control import PD, ConstantReference, PDPlus, SineReference
from rolnn.evaluation import energy_balance
from rolnn.systems.pendulum.config import PendulumParams
from rolnn.systems.pendulum.controllers import AugmentedPDPlus
from rolnn.systems.pendulum.mechanics import AugmentedPendulum
from rolnn.systems.pendulum.tasks import ObservedReference

EPS = 1e-6


def fd_jacobian(f, x, eps=EPS):
    cols = [(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(x.shape[0])]
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("full_rotation", [False, True])
def test_h_roundtrip_and_unit_determinant(rng, full_rotation):
    sys = AugmentedPendulum(PendulumParams(full_rotation=full_rotation))
    a = np.stack([random_aug_state(rng)[0] for _ in range(50)])
    q = sys.h(a)
    np.testing.assert_allclose(sys.h_inv(q), a, atol=1e-13)
    np.testing.assert_allclose(sys.h(sys.h_inv(q)), q, atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(sys.dh(a)), 1.0, atol=1e-12)


def test_dh_and_d2h_against_finite_differences(pendulum, rng):
    for _ in range(5):
        a, _ = random_aug_state(rng)
        np.testing.assert_allclose(pendulum.dh(a), fd_jacobian(pendulum.h, a), atol=1e-8)
        v, w = rng.standard_normal(15), rng.standard_normal(15)
        dj = (pendulum.dh(a + EPS * w) - pendulum.dh(a - EPS * w)) / (2 * EPS)
        np.testing.assert_allclose(pendulum.d2h(a, v, w), dj @ v, atol=1e-8)
        np.testing.assert_allclose(pendulum.d2h(a, v, w), pendulum.d2h(a, w, v), atol=1e-14)


def test_batched_calls_equal_single_calls(pendulum, rng):
    a = np.stack([random_aug_state(rng)[0] for _ in range(4)])
    ad = np.stack([random_aug_state(rng)[1] for _ in range(4)])
    q, qd = pendulum.from_aug(a, ad)
    mb, cb, gb, db = pendulum.dynamics_terms(q, qd)
    for i in range(4):
        m1, c1, g1, d1 = pendulum.dynamics_terms(q[i], qd[i])
        np.testing.assert_allclose(mb[i], m1, atol=1e-12)
        np.testing.assert_allclose(cb[i], c1, atol=1e-12)
        np.testing.assert_allclose(gb[i], g1, atol=1e-12)
        np.testing.assert_allclose(db[i], d1, atol=1e-12)


def test_observed_quantities_are_pushforwards(pendulum, rng):
    """Kinetic energy, potential and dissipation are coordinate invariant; g(q) = dV/dq."""
    a, ad = random_aug_state(rng)
    q, qd = pendulum.from_aug(a, ad)
    mass = pendulum.mass_matrix(q)
    assert 0.5 * qd @ mass @ qd == pytest.approx(0.5 * ad @ pendulum.mass_matrix_aug(a) @ ad, rel=1e-12)
    assert qd @ pendulum.damping(q) @ qd == pytest.approx(ad @ pendulum.damping_aug(a) @ ad, rel=1e-12)
    np.testing.assert_allclose(mass, mass.T, atol=1e-12)
    assert np.linalg.eigvalsh(mass).min() > 0
    grad_v = fd_jacobian(lambda x: np.atleast_1d(pendulum.potential(x)), q)[0]
    np.testing.assert_allclose(pendulum.gravity(q), grad_v, atol=1e-6)


def test_coriolis_is_christoffel_of_observed_mass(pendulum, rng):
    """C_ij = 1/2 sum_k (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_k with dM by finite differences."""
    a, ad = random_aug_state(rng)
    q, qd = pendulum.from_aug(a, ad)
    dm = fd_jacobian(pendulum.mass_matrix, q)  # dm[i, j, k] = dM_ij / dq_k
    c_fd = 0.5 * (np.einsum("ijk,k->ij", dm, qd) + np.einsum("ikj,k->ij", dm, qd) - np.einsum("jki,k->ij", dm, qd))
    np.testing.assert_allclose(pendulum.coriolis(q, qd), c_fd, atol=1e-7)


def test_feedforward_fast_path(pendulum, rng):
    a, ad = random_aug_state(rng)
    q, qd = pendulum.from_aug(a, ad)
    v, w = rng.standard_normal(15), rng.standard_normal(15)
    mass, cor, grav, damp = pendulum.dynamics_terms(q, qd)
    np.testing.assert_allclose(pendulum.feedforward(q, qd, v, w), mass @ w + (cor + damp) @ v + grav, atol=1e-10)
    np.testing.assert_allclose(pendulum.inverse_dynamics(q, qd, pendulum.forward_dynamics(q, qd, w)), w, atol=1e-9)


def test_end_effector_jacobian(pendulum, rng):
    qp = rng.uniform(-2, 2, 3)
    np.testing.assert_allclose(pendulum.end_effector_jacobian(qp), fd_jacobian(pendulum.end_effector, qp), atol=1e-8)
    assert pendulum.end_effector(np.zeros(3)) == pytest.approx([0.0, -sum(pendulum.link_lengths)])


# ------------------------------------------------------------------ along simulated runs
def test_mdot_minus_2c_is_skew_along_a_trajectory(pendulum, rng):
    a, ad = random_aug_state(rng)
    traj = pendulum.simulate(None, duration=0.3, initial=pendulum.from_aug(a, ad))
    dt = traj.dt
    mm = pendulum.mass_matrix
    for k in (50, 150, 250):  # fourth-order central difference (the second-order one's O(dt^2) error is 1e-4)
        mdot = (-mm(traj.q[k + 2]) + 8 * mm(traj.q[k + 1]) - 8 * mm(traj.q[k - 1]) + mm(traj.q[k - 2])) / (12 * dt)
        n = mdot - 2 * pendulum.coriolis(traj.q[k], traj.qd[k])
        scale = np.abs(mdot).max()
        assert np.abs(n + n.T).max() < 1e-4 * scale
        assert np.abs(n - n.T).max() > 1e-2 * scale  # not trivially zero


def test_simulated_accelerations_match_analytic_model(pendulum, rng):
    a, ad = random_aug_state(rng)
    ref = ObservedReference(pendulum, ConstantReference(np.zeros(15)))
    ctrl = PD(np.full(15, 5.0), np.full(15, 0.5), ref)
    traj = pendulum.simulate(ctrl, duration=0.2, initial=pendulum.from_aug(a, ad))
    qdd = pendulum.forward_dynamics(traj.q, traj.qd, traj.tau)
    np.testing.assert_allclose(traj.qdd, qdd, atol=1e-8 * max(1.0, np.abs(qdd).max()))
    np.testing.assert_allclose(traj.q, pendulum.h(traj.q_aug), atol=1e-14)


def test_energy_balance_unforced(pendulum, rng):
    a, ad = random_aug_state(rng)
    traj = pendulum.simulate(None, duration=2.0, initial=pendulum.from_aug(a, ad))
    bal = energy_balance(pendulum, traj)
    assert bal["dissipated"][-1] > 1e-2 * np.ptp(bal["energy"])  # damping visibly removes energy ...
    assert bal["defect"] < 1e-5  # ... and exactly the dissipated amount


def test_energy_balance_with_control(pendulum, rng):
    a, ad = random_aug_state(rng)
    ref = ObservedReference(pendulum, SineReference(np.full(15, 0.01), np.ones(15), np.zeros(15)))
    ctrl = PD(np.full(15, 10.0), np.full(15, 1.0), ref)
    traj = pendulum.simulate(ctrl, duration=1.0, initial=pendulum.from_aug(a, ad))
    bal = energy_balance(pendulum, traj)
    assert np.abs(bal["work"]).max() > 1e-2 * np.ptp(bal["energy"])
    assert bal["defect"] < 1e-5


def _sine(rng):
    q0 = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.005, 0.005, 12)])
    amp = np.concatenate([rng.uniform(0.3, 0.6, 3), rng.uniform(0.005, 0.01, 12)])
    freq = np.concatenate([rng.uniform(0.1, 0.5, 3), rng.uniform(0.1, 0.5, 12)])
    return SineReference.through(q0, amp, freq)


# well-damped test gains: the law and the model's exactness are under test, not the paper's gains.
# The 1 kHz zero-order hold leaves an O(dt * jerk / Kp) error, hence slow (<= 0.5 Hz) sines here.
KP_TEST, KD_TEST = np.full(15, 100.0), np.full(15, 20.0)


def test_pd_plus_with_exact_model_tracks_sine(pendulum, rng):
    """PD+ (eq. pd_ff_controllaw) in observed coordinates, exact model: < 1e-3 after transients."""
    aug_ref = _sine(rng)
    ref = ObservedReference(pendulum, aug_ref)
    ctrl = PDPlus(pendulum, KP_TEST, KD_TEST, ref)
    a0, ad0, _ = aug_ref(0.0)
    a0 = a0 + np.concatenate([[0.05, -0.05, 0.05], np.zeros(12)])  # start off the reference
    traj = pendulum.simulate(ctrl, duration=3.0, initial=pendulum.from_aug(a0, ad0))
    err = np.linalg.norm(traj.q - np.stack([ref(t)[0] for t in traj.t]), axis=1)
    assert err[0] > 0.05
    assert err[traj.t > 2.0].max() < 1e-3


def test_augmented_pd_plus_tracks_sine(pendulum, rng):
    aug_ref = _sine(rng)
    ctrl = AugmentedPDPlus(pendulum, KP_TEST, KD_TEST, aug_ref)
    a0, ad0, _ = aug_ref(0.0)
    traj = pendulum.simulate(ctrl, duration=3.0, initial=pendulum.from_aug(a0 + 0.02, ad0))
    err = np.linalg.norm(traj.q_aug - np.stack([aug_ref(t)[0] for t in traj.t]), axis=1)
    assert err[traj.t > 2.0].max() < 1e-3


def test_pd_keeps_steady_state_error_under_gravity(pendulum):
    """The paper's premise for regulation: model-free PD settles where Kp e + g(q) = 0, not at q_d."""
    from scipy.optimize import fsolve

    target = pendulum.h(np.r_[1.0, 0.0, 0.0, np.zeros(12)])
    ref = ConstantReference(target)
    kp = np.diag((25.0, 15.0, 10.0) + (1.5,) * 12)
    ctrl = PD(kp, np.full(15, 5.0), ref)
    traj = pendulum.simulate(ctrl, duration=25.0, initial=(pendulum.h(np.zeros(15)), np.zeros(15)))  # settled to < 1e-5
    q_star = fsolve(lambda q: kp @ (q - target) + pendulum.gravity(q), target, xtol=1e-12)
    assert np.linalg.norm(q_star - target) > 0.1  # a real steady-state error ...
    np.testing.assert_allclose(traj.q[-1], q_star, atol=1e-4)  # ... and PD reaches exactly it
