"""The input-effect term (ours, rolnn.core.effect; issue: the puppet's input map): known answers, its gradient,
its place in training, and the puppet's counterfactual pairs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rolnn.core.effect import EffectPairs, input_effect_loss
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.core.training import TrainSettings, Windows, train, windows_sha256

CONFIG = ModelConfig(dims=(6, 5, 2), hidden=(8,), n_inputs=2, actuation_hidden=(8,))


def _model(dtype: torch.dtype = torch.float64, seed: int = 0) -> ROLNN:
    return ROLNN.from_config(dataclasses.replace(CONFIG, seed=seed), dtype=dtype)


def _pairs_of(model: ROLNN, rng: np.random.Generator, p: int = 5, steps: int = 6, at: tuple[int, ...] = (3, 6),
              dt: float = 0.01) -> EffectPairs:
    """Pairs whose 'true' effect is the model's own (so that its loss is 0)."""
    dtype = next(model.parameters()).dtype
    q0 = torch.tensor(rng.normal(size=(p, 6)) * 0.3, dtype=dtype)
    qd0 = torch.tensor(rng.normal(size=(p, 6)) * 0.3, dtype=dtype)
    u = torch.tensor(rng.normal(size=(p, steps, 2)), dtype=dtype)
    with torch.no_grad():
        z0, zd0 = model.ae.reduce_fast(q0, qd0)
        runs = [model.rollout(z0, zd0, x, dt, hold="latent", fused=False)[0] for x in (u, torch.zeros_like(u))]
        dq = model.decode(runs[0][:, list(at)].reshape(-1, 2)) - model.decode(runs[1][:, list(at)].reshape(-1, 2))
    return EffectPairs(q0, qd0, u, dq.reshape(p, len(at), 6), at, dt)


def test_input_effect_loss_known_answers(rng):
    """0 for pairs made by the model itself; exactly 1 for a model without an input (B_theta = 0), whatever its
    drift; the pair batch is deterministic in its seed."""
    model = _model()
    pairs = _pairs_of(model, rng)
    assert float(input_effect_loss(model, pairs)) < 1e-20
    other = _pairs_of(_model(seed=1), rng)
    with torch.no_grad():
        for p in model.actuation.parameters():
            p.zero_()
    assert float(input_effect_loss(model, other)) == pytest.approx(1.0, abs=1e-12)
    assert pairs.scale == pytest.approx(float((pairs.dq ** 2).sum(-1).mean()))
    assert torch.equal(pairs.batch(3, [0, 1, 2]), pairs.batch(3, [0, 1, 2])) and len(pairs.batch(99, [0])) == 5


class _Effect(torch.nn.Module):
    """input_effect_loss as a module of the model (for torch.func.functional_call)."""

    def __init__(self, model: ROLNN, pairs: EffectPairs) -> None:
        super().__init__()
        self.model, self.pairs = model, pairs

    def forward(self) -> torch.Tensor:
        return input_effect_loss(self.model, self.pairs)


def test_input_effect_loss_gradient_reaches_the_input_map(rng):
    """The term trains B_theta: gradcheck in float64 of the loss in B_theta's output bias, through the rollout
    and the decoder."""
    model = _model()
    target = _pairs_of(_model(seed=1), rng, p=2, steps=3, at=(3,))
    wrapper = _Effect(model, target)
    name, last = list(wrapper.named_parameters())[-1]
    assert name.startswith("model.actuation")
    bias = last.detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda b: torch.func.functional_call(wrapper, {name: b}, ()), (bias,),
                                    eps=1e-6, atol=1e-6)
    input_effect_loss(model, target).backward()
    assert float(last.grad.abs().sum()) > 0


def test_training_with_the_effect_term_logs_it_and_resumes_bitwise(tmp_path, rng):
    """TrainSettings.effect_weight adds the term (logged as input_effect); the pairs are part of the windows' record;
    the settings without it keep their old dict (the keys of runs made before it); a resumed run is the uninterrupted
    one."""
    pairs = _pairs_of(_model(torch.float32, seed=1), rng, p=8)
    w, h = 16, 3
    win = Windows(q=torch.tensor(rng.normal(size=(w, h + 1, 6)) * 0.3, dtype=torch.float32),
                  qd=torch.tensor(rng.normal(size=(w, h + 1, 6)) * 0.3, dtype=torch.float32),
                  tau=torch.tensor(rng.normal(size=(w, h, 2)), dtype=torch.float32), effect=pairs)
    s = TrainSettings(n_windows=w, horizon=h, epochs=3, batch_size=8, snapshots=(0, 3), hold="latent",
                      effect_weight=1.0, effect_batch=4, checkpoint_every=1)
    assert "effect_weight" not in TrainSettings().to_dict() and s.to_dict()["effect_weight"] == 1.0
    assert windows_sha256(win) != windows_sha256(dataclasses.replace(win, effect=None))
    m1, log1 = train(win, tmp_path / "a", s, CONFIG, progress=False)
    assert all("input_effect" in e and np.isfinite(e["input_effect"]) for e in log1)
    train(win, tmp_path / "b", dataclasses.replace(s, epochs=1), CONFIG, progress=False)
    m2, log2 = train(win, tmp_path / "b", s, CONFIG, progress=False)
    for a, b in zip(m1.state_dict().values(), m2.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="counterfactual pairs"):
        train(dataclasses.replace(win, effect=None), tmp_path / "c", s, CONFIG, progress=False)


def test_effect_pairs_validate_their_shapes(rng):
    q = torch.zeros(3, 4)
    u = torch.ones(3, 5, 2)
    dq = torch.ones(3, 2, 4)
    with pytest.raises(ValueError, match="at must"):
        EffectPairs(q, q, u, dq, (2, 9), 0.01)
    with pytest.raises(ValueError, match="dq must"):
        EffectPairs(q, q, u, dq[:, :1], (2, 5), 0.01)
    with pytest.raises(ValueError, match="no effect"):
        EffectPairs(q, q, u, 0 * dq, (2, 5), 0.01)
    with pytest.raises(ValueError, match="NaN"):
        EffectPairs(q, q, u * float("nan"), dq, (2, 5), 0.01)


def test_puppet_effect_pairs_continue_the_data_runs(tmp_path):
    """The commanded arm of a pair is the data run itself from that state (to the solver's warm start), the held arm
    differs from it; the cache returns the same pairs."""
    from rolnn.systems.puppet.data import run_command
    from rolnn.systems.puppet.effects import EffectSettings, effect_pairs
    from rolnn.systems.puppet.scene import Puppet

    s = EffectSettings(starts=2, steps=5, dt=0.004, at=(2, 5), seed=3)
    pairs = effect_pairs(s, duration=0.4, combos=[(0, 1)], directory=tmp_path)
    assert pairs.q0.shape == (2, 351) and pairs.u.shape == (2, 5, 3) and pairs.dq.shape == (2, 2, 351)
    puppet = Puppet()
    run = puppet.simulate(run_command((0, 1), 0.4), 0.4, record_every=1, record_qpos=True)
    ks = np.sort(np.random.default_rng([3, 4049, 0]).integers(0, 200 - 10, 2))
    for p, k in enumerate(ks):
        q, qd = puppet.observe_state(run.meta["qpos"][k], run.meta["qvel"][k])
        np.testing.assert_allclose(pairs.q0[p].numpy(), q, atol=1e-6)
        np.testing.assert_allclose(pairs.qd0[p].numpy(), qd, atol=1e-5)
        np.testing.assert_allclose(pairs.u[p].numpy(), run.tau[k:k + 10:2], atol=1e-6)
        # the commanded arm is the data run on from its state (to the solver's warm start, lost on a restart)
        q5, _ = puppet.observe_state(run.meta["qpos"][k + 10], run.meta["qvel"][k + 10])
        held = puppet.simulate(lambda t, q, qd: np.zeros(3), 0.024, record_every=1,
                               initial=(run.meta["qpos"][k], run.meta["qvel"][k]))
        np.testing.assert_allclose(pairs.dq[p, 1].numpy(), q5 - held.q[11], atol=1e-5)
    assert float(pairs.dq.abs().max()) > 0
    again = effect_pairs(s, duration=0.4, combos=[(0, 1)], directory=tmp_path)
    assert torch.equal(again.dq, pairs.dq)
    with pytest.raises(ValueError, match="multiple of the physics step"):
        EffectSettings(dt=0.003)
