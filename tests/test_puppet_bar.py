"""The wrist as a velocity input (ours, rolnn.systems.puppet.bar; issue: the puppet's input map): the bar's angles
as the integral of the commands, in the data and in the controller, and a tiny bar-angle ablation end to end."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rolnn.control import ConstantReference, UnderactuatedLatentPDPlus, make_controller
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.systems.puppet import ablations as ab
from rolnn.systems.puppet.bar import BarAngleLatentPDPlus, bar_inputs, command_integral, uses_bar_input
from rolnn.systems.puppet.config import QUICK_PUPPET_REGULATION
from rolnn.systems.puppet.data import generate_puppet_dataset
from rolnn.systems.puppet.training import make_puppet_windows

TINY = ModelConfig(dims=(6, 5, 2), hidden=(8,), n_inputs=3, actuation_hidden=(8,), bar_input=True)


def test_the_bar_angles_integrate_the_held_commands():
    c = np.array([0.3, -0.2, 0.1])
    t, theta = command_integral(lambda t, q, qd: c, 0.01, 0.002)
    np.testing.assert_allclose(t, np.arange(6) * 0.002)
    np.testing.assert_allclose(theta, t[:, None] * c, atol=1e-15)
    u = np.arange(12.0).reshape(2, 2, 3)
    th = bar_inputs(u, 0.5, theta0=np.ones(3))
    np.testing.assert_allclose(th[:, 0], 1.0)  # q_bar at the first step's start: theta0
    np.testing.assert_allclose(th[:, 1], 1.0 + 0.5 * u[:, 0])
    with pytest.raises(ValueError, match="dt"):
        bar_inputs(u, 0.0)
    with pytest.raises(ValueError, match="n_inputs"):
        ModelConfig(bar_input=True)
    assert "bar_input" not in ModelConfig().to_dict() and ModelConfig.from_dict(TINY.to_dict()) == TINY


def test_bar_windows_hold_the_integral_of_the_commands(tmp_path):
    """The bar-angle windows are the same windows with q_bar in the input slot: its steps are the commands' dt."""
    ds = generate_puppet_dataset(duration=0.5, combos=[(0, 1), (2, 3)], directory=tmp_path, progress=False)
    plain = make_puppet_windows(ds, 16, 5, seed=3)
    bar = make_puppet_windows(ds, 16, 5, seed=3, bar_input=True)
    assert torch.equal(plain.q, bar.q) and bar.tau.shape == plain.tau.shape
    step = (bar.tau[:, 1:] - bar.tau[:, :-1]).numpy()
    # the plain windows hold u at the 100 Hz copy's samples; q_bar integrates the command on the 2 ms physics grid:
    # they differ by at most |du/dt| x 10 ms per 1 ms step (the profiles' |du/dt| <= 1 rad/s^2)
    np.testing.assert_allclose(step, 1e-3 * plain.tau[:, :-1].numpy(), atol=1e-5)
    assert float(bar.tau.abs().max()) > 0


def test_the_bar_angle_controller_integrates_what_it_sent_and_drives_the_bar():
    """u = k_bar (q_bar* - q_bar) with q_bar* the underactuated lift of the latent PD+ torque and q_bar the integral
    of the commands sent; scaled to u_max; built by the registry for a bar-angle model."""
    torch.manual_seed(0)
    model = ROLNN.from_config(TINY, dtype=torch.float64)
    assert uses_bar_input(model) and not uses_bar_input(object())
    rng = np.random.default_rng(0)
    ref = ConstantReference(rng.normal(size=6) * 0.1)
    kp, kd = np.eye(2), 0.1 * np.eye(2)
    lift = UnderactuatedLatentPDPlus(model, kp, kd, ref)
    ctrl = make_controller("underactuated_bar", ref, kp, kd, model=model, bar_gain=4.0)
    assert isinstance(ctrl, BarAngleLatentPDPlus)
    q, qd = rng.normal(size=6) * 0.1, np.zeros(6)
    sent = []
    for t in (0.0, 0.002, 0.005):
        u = ctrl(t, q, qd)
        expect = 4.0 * (lift(t, q, qd) - (sum(s * d for s, d in zip(sent, (0.002, 0.003), strict=False))
                                          if sent else 0.0))
        np.testing.assert_allclose(u, expect, rtol=1e-12, atol=1e-12)
        sent.append(u)
    slow = BarAngleLatentPDPlus(model, kp, kd, ref, u_max=1e-6)
    assert np.linalg.norm(slow(0.0, q, qd)) == pytest.approx(1e-6) and slow.saturated == 1
    with pytest.raises(ValueError, match="bar_gain"):
        BarAngleLatentPDPlus(model, kp, kd, ref, bar_gain=0.0)


def test_a_tiny_bar_angle_ablation_trains_and_is_scored(tmp_path):
    tiny = ab.Ablation("tiny_bar", horizon=3, epochs=1, n_windows=8, bar_input=True)
    assert tiny.model_config().bar_input and tiny.key() != dataclasses.replace(tiny, bar_input=False).key()
    settings = dataclasses.replace(QUICK_PUPPET_REGULATION, n_candidates=1, pulse_seconds=(0.3, 0.5), settle=0.6,
                                   duration=0.6)
    r = ab.run_task(tiny, tmp_path, settings=settings, grid=(1.0,))
    assert r["epochs"] == 1 and -1 <= r["actuation"]["median_cos"] <= 1
    assert len(r["regulation"]["final_mm"]) == 1
    assert ab.ABLATIONS["bar_input"].model_config().bar_input
