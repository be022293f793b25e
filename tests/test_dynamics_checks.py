"""The checks of the learned latent dynamics against the true system pulled back through the model's embedding
(issue: latent dynamics to convergence, deliverable 1 (a), (b)): known answers first."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rolnn.core.model import ROLNN, ModelConfig
from rolnn.evaluation import acceleration_check, gravity_check, nominal_terms


@pytest.fixture(scope="module")
def model() -> ROLNN:
    return ROLNN.from_config(ModelConfig(seed=4), dtype=torch.float64)


def _states(system, rng, n=12):
    q_aug = np.concatenate([rng.uniform(-1.2, 1.2, (n, 3)), rng.uniform(-0.02, 0.02, (n, 12))], axis=1)
    qd_aug = np.concatenate([rng.uniform(-1.0, 1.0, (n, 3)), rng.uniform(-0.05, 0.05, (n, 12))], axis=1)
    return system.h(q_aug), (system.dh(q_aug) @ qd_aug[..., None])[..., 0]


def test_the_nominal_terms_are_the_known_answer(model, pendulum, rng):
    """With the true system pulled back as the 'learned' terms, gravity has ratio 1, cosine 1 and no error, and so
    has the acceleration under any force."""
    q, qd = _states(pendulum, rng)
    nominal = nominal_terms(model, pendulum)
    g = gravity_check(model, pendulum, q, learned=nominal)
    assert g["norm_ratio"]["median"] == pytest.approx(1.0, abs=1e-12)
    assert g["cosine"]["median"] == pytest.approx(1.0, abs=1e-12)
    assert g["acceleration_error"]["median"] < 1e-10 and g["n_states"] == 12
    tau = rng.normal(size=q.shape)
    a = acceleration_check(model, pendulum, q, qd, tau, learned=nominal)
    assert np.max(a["per_state"]) < 1e-9


def test_scaled_and_reversed_gravity_read_as_such(model, pendulum, rng):
    """A gravity of half the size reads ratio 0.5, cosine 1, acceleration error 0.5; a reversed one cosine -1 and
    error 2 (same mass matrix)."""
    q, _ = _states(pendulum, rng)
    nominal = nominal_terms(model, pendulum)
    for factor, cos, err in ((0.5, 1.0, 0.5), (-1.0, -1.0, 2.0)):
        def scaled(z, zd, f=factor):
            t = nominal(z, zd)
            return {**t, "g": f * t["g"]}

        g = gravity_check(model, pendulum, q, learned=scaled)
        assert g["norm_ratio"]["median"] == pytest.approx(abs(factor), rel=1e-10)
        assert g["cosine"]["median"] == pytest.approx(cos, abs=1e-10)
        assert g["acceleration_error"]["median"] == pytest.approx(err, rel=1e-8)


def test_checks_of_a_learned_model_are_finite_and_shaped(model, pendulum, rng):
    q, qd = _states(pendulum, rng)
    g = gravity_check(model, pendulum, q)
    assert set(g["per_state"]) == {"norm_ratio", "cosine", "acceleration_error"}
    assert all(np.isfinite(v).all() and v.shape == (12,) for v in g["per_state"].values())
    assert -1.0 <= g["cosine"]["median"] <= 1.0
    a = acceleration_check(model, pendulum, q, qd, rng.normal(size=q.shape))
    assert np.isfinite(a["per_state"]).all() and a["acceleration_error"]["p90"] >= a["acceleration_error"]["median"]
    with pytest.raises(ValueError, match="one force per state"):
        acceleration_check(model, pendulum, q, qd, rng.normal(size=(3, 15)))


def test_prediction_check_reads_the_rollout_it_makes(model, pendulum):
    """(d) against a direct computation (the decoded rollout of rollout_errors from the same start, the same
    random draws), in observed and in joint coordinates; a horizon the runs cannot hold is refused."""
    from rolnn.evaluation import prediction_check, rollout_errors

    rng = np.random.default_rng(2)
    q_aug = np.cumsum(1e-3 * rng.normal(size=(3, 120, 15)), axis=1)
    q = pendulum.h(q_aug)
    qd = np.gradient(q, 1e-3, axis=1)
    tau = rng.normal(size=q.shape)
    ref = rollout_errors(model, q, qd, tau, 1e-3, 100, n_starts=1, seed=3)
    pred, true = ref["example_pred"], ref["example_true"]
    got = prediction_check(model, q, qd, tau, 1e-3, horizons=(0.01, 0.1), n_starts=1, seed=3)
    assert set(got) == {"0.01", "0.1"}
    for key, k in (("0.01", 10), ("0.1", 100)):
        assert got[key]["error"] == pytest.approx(np.linalg.norm(pred[k] - true[k]), rel=1e-9)
        assert got[key]["motion"] == pytest.approx(np.linalg.norm(true[k] - true[0]), rel=1e-12)
    def angles(x):
        return pendulum.h_inv(x)[..., :3]

    got = prediction_check(model, q, qd, tau, 1e-3, horizons=(0.1,), n_starts=1, seed=3, coordinates=angles)
    assert got["0.1"]["error"] == pytest.approx(np.linalg.norm(angles(pred[100]) - angles(true[100])), rel=1e-9)
    with pytest.raises(ValueError, match="horizons"):
        prediction_check(model, q, qd, tau, 1e-3, horizons=(1.0,))


def test_a_diverged_prediction_counts_as_infinite_and_is_not_mapped(model, pendulum, monkeypatch):
    """A rollout that blows up (NaN) is an infinite error at that horizon, and the coordinate map (which refuses
    NaN, as the inverse observation map does) never sees it; the others are scored as usual."""
    from rolnn.evaluation import prediction_check

    rng = np.random.default_rng(2)
    q_aug = np.cumsum(1e-3 * rng.normal(size=(3, 120, 15)), axis=1)
    q = pendulum.h(q_aug)
    qd = np.gradient(q, 1e-3, axis=1)
    tau = rng.normal(size=q.shape)
    rollout = ROLNN.rollout

    def blows_up_late(self, z0, zd0, tau, dt):
        zs, zds = rollout(self, z0, zd0, tau, dt)
        zs = zs.clone()
        zs[0, 50:] = float("nan")  # the first start diverges after 50 steps
        return zs, zds

    monkeypatch.setattr(ROLNN, "rollout", blows_up_late)
    got = prediction_check(model, q, qd, tau, 1e-3, horizons=(0.01, 0.1), n_starts=1, seed=3,
                           coordinates=lambda x: pendulum.h_inv(x)[..., :3])  # h_inv raises on NaN
    assert np.isfinite(got["0.01"]["error"]) and got["0.1"]["error"] == float("inf")
