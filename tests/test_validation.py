"""Bad inputs fail early with a message that names the argument."""

from __future__ import annotations

import numpy as np
import pytest

from rolnn.control import PD, ConstantReference, Diverged, PDPlus, SineReference, validate_gain
from rolnn.systems.pendulum.config import DataSettings, PendulumParams


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda p: p.mass_matrix(np.zeros(14)), "q must have shape"),
        (lambda p: p.mass_matrix_aug(np.full(15, np.nan)), "q_aug contains NaN"),
        (lambda p: p.coriolis(np.zeros(15), np.zeros(3)), "qd must have shape"),
        (lambda p: p.forward_dynamics(np.zeros(15), np.zeros(15), np.full(15, np.inf)), "tau contains NaN"),
        (lambda p: p.h_inv(np.zeros((2, 16))), "q must have shape"),
        (lambda p: p.d2h(np.zeros(15), np.zeros(12)), "v must have shape"),
        (lambda p: p.simulate(None, 1.0, initial=(np.zeros(3), np.zeros(15))), r"q0 must have shape \(15,\)"),
        (lambda p: p.simulate(None, 1.0, initial=(np.zeros((2, 15)), np.zeros(15))), r"q0 must have shape \(15,\)"),
        (lambda p: p.simulate(None, 1.0, initial=(np.zeros(15), np.full(15, np.nan))), "qd0 contains NaN"),
        (lambda p: p.simulate(None, -1.0, initial=(np.zeros(15), np.zeros(15))), "duration"),
        (lambda p: p.simulate(None, 1.0, dt=0.5, initial=(np.zeros(15), np.zeros(15))), "dt must lie"),
    ],
)
def test_bad_system_inputs(pendulum, call, match):
    with pytest.raises(ValueError, match=match):
        call(pendulum)


def test_controller_returning_nan_is_reported(pendulum):
    with pytest.raises(Diverged, match=r"controller returned a non-finite force at t = 0.0000"):
        pendulum.simulate(lambda t, q, qd: np.full(15, np.nan), 0.01, initial=(np.zeros(15), np.zeros(15)))
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        pendulum.simulate(lambda t, q, qd: np.zeros(3), 0.01, initial=(np.zeros(15), np.zeros(15)))


def test_divergence_is_reported(pendulum):
    wild = PD(np.full(15, 1e9), np.full(15, 1e-9), ConstantReference(np.ones(15)))
    with pytest.raises((FloatingPointError, ValueError), match="NaN"):
        pendulum.simulate(wild, 1.0, initial=(np.zeros(15), np.zeros(15)))


@pytest.mark.parametrize(
    ("gain", "match"),
    [
        (np.ones(14), r"shape \(15,\)"),
        (-np.ones(15), "positive definite"),
        (np.r_[np.ones(14), 0.0], "positive definite"),
        (np.r_[np.ones(14), np.nan], "NaN"),
        (np.eye(15) + np.triu(np.ones((15, 15)), 1), "symmetric"),
    ],
)
def test_gain_validation(gain, match):
    with pytest.raises(ValueError, match=f"gain Kp.*{match}|{match}"):
        validate_gain(gain, 15, "Kp")


def test_gain_accepts_diagonal_and_matrix():
    np.testing.assert_array_equal(validate_gain(np.arange(1, 4), 3, "Kp"), np.diag([1.0, 2.0, 3.0]))
    k = np.array([[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_array_equal(validate_gain(k, 2, "Kd"), k)


def test_controller_checks(pendulum):
    ref = ConstantReference(np.zeros(15))
    with pytest.raises(ValueError, match="Kd"):
        PD(np.ones(15), np.zeros(15), ref)
    ctrl = PDPlus(pendulum, np.ones(15), np.ones(15), ref)
    with pytest.raises(Diverged, match="NaN/Inf state"):
        ctrl(0.0, np.full(15, np.nan), np.zeros(15))
    with pytest.raises(ValueError, match="shape"):
        ctrl(0.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="system has n"):
        PDPlus(pendulum, np.ones(3), np.ones(3), ConstantReference(np.zeros(3)))


def test_reference_checks():
    with pytest.raises(ValueError, match="frequency must have shape"):
        SineReference(np.ones(3), np.ones(2), np.zeros(3))
    with pytest.raises(ValueError, match="frequency must be >= 0"):
        SineReference(np.ones(3), -np.ones(3), np.zeros(3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"link_lengths": (1.0, -1.0, 1.0)}, "link_lengths"),
        ({"link_masses": (1.0, 1.0)}, "link_masses"),
        ({"pend_damping": float("nan")}, "pend_damping"),
        ({"mesh_mass": 0.0}, "mesh_mass"),
        ({"eps": 2.0}, "eps"),
    ],
)
def test_bad_params(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PendulumParams(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_unforced": -1}, "n_unforced"),
        ({"n_tracking": 1.5}, "n_tracking"),
        ({"n_unforced": 0, "n_regulation": 0, "n_tracking": 0}, "zero trajectories"),
        ({"duration": float("nan")}, "duration"),
        ({"dt": 0.1}, "dt"),
    ],
)
def test_bad_data_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DataSettings(**kwargs)
