"""The analytic augmented model against MuJoCo (mj_fullM, qfrc_bias, mj_inverse, mj_forward)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from conftest import random_aug_state
from rolnn.systems.pendulum.config import PendulumParams
from rolnn.systems.pendulum.mechanics import AugmentedPendulum

# A single uniform rod of mass m and length l on a hinge, written by hand: a known-answer check of the
# conventions the MJCF builder relies on (axis "0 -1 0", explicit inertial, gravity along -z).
ROD_MJCF = """
<mujoco><option timestep="0.001" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody><body><joint name="hinge" type="hinge" axis="0 -1 0"/>
    <inertial pos="0 0 -0.5" mass="2.0" diaginertia="0.16666666666666666 0.16666666666666666 1e-4"/>
  </body></worldbody></mujoco>
"""


@pytest.fixture
def rod() -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_string(ROD_MJCF)
    return m, mujoco.MjData(m)


def test_rod_known_answer(rod):
    m, d = rod
    q = 0.7
    d.qpos[0] = q
    mujoco.mj_forward(m, d)
    mass, length, g = 2.0, 1.0, 9.81
    full = np.zeros((1, 1))
    mujoco.mj_fullM(m, d, full)
    assert full[0, 0] == pytest.approx(mass * length**2 / 3, rel=1e-12)
    assert d.qfrc_bias[0] == pytest.approx(mass * g * length / 2 * np.sin(q), rel=1e-12)
    # positive angle swings the tip towards +x
    assert d.xipos[1, 0] == pytest.approx(0.5 * np.sin(q), rel=1e-12)


def test_rod_matches_one_link_formula():
    """Our planar-chain formula with two negligible outer links reduces to the rod."""
    sys = AugmentedPendulum(PendulumParams(link_lengths=(1.0, 1e-2, 1e-2), link_masses=(2.0, 1e-4, 1e-4)))
    a = np.zeros(15)
    a[0] = 0.7
    assert sys.mass_matrix_aug(a)[0, 0] == pytest.approx(2.0 / 3, rel=1e-3)
    assert sys.gravity_aug(a)[0] == pytest.approx(9.81 * np.sin(0.7), rel=1e-3)


def test_mass_matrix_matches_mj_fullM(pendulum, rng):
    m = pendulum.mj_model
    d = mujoco.MjData(m)
    full = np.zeros((15, 15))
    for _ in range(20):
        a, ad = random_aug_state(rng)
        d.qpos[:], d.qvel[:] = a, ad
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        np.testing.assert_allclose(pendulum.mass_matrix_aug(a), full, atol=1e-12, rtol=1e-12)


def test_bias_matches_qfrc_bias_and_passive(pendulum, rng):
    m = pendulum.mj_model
    d = mujoco.MjData(m)
    for _ in range(20):
        a, ad = random_aug_state(rng)
        d.qpos[:], d.qvel[:] = a, ad
        mujoco.mj_forward(m, d)
        cor = pendulum.coriolis_aug(a, ad) @ ad
        grav = pendulum.gravity_aug(a)
        damp = pendulum.damping_aug(a) @ ad
        # MuJoCo: bias = Coriolis + gravity; passive = -(springs + damping)
        np.testing.assert_allclose(d.qfrc_bias[:3], cor[:3] + grav[:3], atol=1e-11)
        np.testing.assert_allclose(d.qfrc_bias - d.qfrc_passive, cor + grav + damp, atol=1e-11)


def test_inverse_dynamics_matches_mj_inverse(pendulum, rng):
    m = pendulum.mj_model
    d = mujoco.MjData(m)
    for _ in range(10):
        a, ad = random_aug_state(rng)
        add = rng.standard_normal(15)
        d.qpos[:], d.qvel[:], d.qacc[:] = a, ad, add
        mujoco.mj_inverse(m, d)
        tau = (pendulum.mass_matrix_aug(a) @ add + (pendulum.coriolis_aug(a, ad) + pendulum.damping_aug(a)) @ ad
               + pendulum.gravity_aug(a))
        np.testing.assert_allclose(d.qfrc_inverse, tau, atol=1e-10)


def test_forward_dynamics_matches_mujoco_through_h(pendulum, rng):
    """MuJoCo's acceleration under dh^T tau, mapped by qdd = dh qdd_aug + d2h[qd_aug, qd_aug]."""
    m = pendulum.mj_model
    d = mujoco.MjData(m)
    for _ in range(10):
        a, ad = random_aug_state(rng)
        tau = rng.standard_normal(15) * 5
        j = pendulum.dh(a)
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = a, ad, j.T @ tau
        mujoco.mj_forward(m, d)
        qdd_mj = j @ d.qacc + pendulum.d2h(a, ad)
        q, qd = pendulum.from_aug(a, ad)
        np.testing.assert_allclose(pendulum.forward_dynamics(q, qd, tau), qdd_mj, atol=1e-9, rtol=1e-9)


def test_mesh_is_not_affected_by_gravity_and_decoupled(pendulum, rng):
    a, ad = random_aug_state(rng)
    mass = pendulum.mass_matrix_aug(a)
    assert np.all(mass[:3, 3:] == 0)
    b = np.zeros(15)
    b[3:] = a[3:]
    # at rest with the mesh displaced only springs act on the mesh, nothing on the pendulum
    np.testing.assert_allclose(pendulum.gravity_aug(b)[3:], pendulum.mesh_stiffness @ a[3:], atol=1e-14)
    np.testing.assert_allclose(pendulum.gravity_aug(b)[:3], 0, atol=1e-14)
