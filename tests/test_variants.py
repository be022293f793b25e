"""The two augmented pendulums of DESIGN section 3: `paper` (block-diagonal h, the default) and `coupled`."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_aug_state
from rolnn.core.geometry import riemannian_angle
from rolnn.systems.pendulum.config import PENDULUM_RUNS, PENDULUM_VARIANTS, TRAIN_SET, PendulumParams, pendulum_params
from rolnn.systems.pendulum.data import settings_hash
from rolnn.systems.pendulum.mechanics import AugmentedPendulum


def _residual_angles_of_linear_embedding(system: AugmentedPendulum, rng: np.random.Generator, n: int = 200
                                         ) -> np.ndarray:
    """90 deg - alpha (eq. riemannian_angle_between_image_and_nullspace) for the linear embedding (I_3 0)^T with
    d rho = (I_3 0): P = diag(I_3, 0), at random states and velocities, against the true M(q)."""
    states = [random_aug_state(rng) for _ in range(n)]
    a = np.stack([s[0] for s in states])
    ad = np.stack([s[1] for s in states])
    q, qd = system.from_aug(a, ad)
    p = np.zeros((15, 15))
    p[:3, :3] = np.eye(3)
    return np.pi / 2 - riemannian_angle(np.broadcast_to(p, (n, 15, 15)), qd, system.mass_matrix(q))


def test_variants_are_named_presets():
    assert PendulumParams().variant == "paper" and PendulumParams().coupling == 0.0
    assert pendulum_params("coupled").coupling == 0.4 and pendulum_params("coupled").variant == "coupled"
    assert PendulumParams(coupling=0.1).variant == "custom"
    assert set(PENDULUM_RUNS) == set(PENDULUM_VARIANTS)
    with pytest.raises(ValueError, match="unknown pendulum variant 'papr'; choose one of"):
        pendulum_params("papr")
    with pytest.raises(ValueError, match="coupling must lie in"):
        PendulumParams(coupling=float("nan"))
    # the data cache is keyed by the variant
    assert settings_hash(TRAIN_SET, pendulum_params("paper")) != settings_hash(TRAIN_SET, pendulum_params("coupled"))


def test_paper_variant_linear_embedding_is_m_orthogonal(rng):
    """Paper Sec. experiments:pendulum calls phi(z) = (I_3 0)^T z fully M-orthogonal: true for `paper` (M has no
    pendulum-mesh cross block in observed coordinates), residual angle 0 to round-off at random states."""
    system = AugmentedPendulum(pendulum_params("paper"))
    res = _residual_angles_of_linear_embedding(system, rng)
    assert np.max(res) < 1e-10
    a, _ = random_aug_state(rng)
    m = system.mass_matrix(system.h(a))
    np.testing.assert_allclose(m[:3, 3:], 0.0, atol=1e-14)


def test_coupled_variant_linear_embedding_is_not_m_orthogonal(rng):
    system = AugmentedPendulum(pendulum_params("coupled"))
    res = np.degrees(_residual_angles_of_linear_embedding(system, rng))
    assert np.median(res) > 1.0
    assert system.variant == "coupled"


def test_variants_share_the_physics(rng):
    """Same augmented dynamics and pendulum chart; only the observed mesh differs."""
    paper, coupled = (AugmentedPendulum(pendulum_params(v)) for v in ("paper", "coupled"))
    a, ad = random_aug_state(rng)
    np.testing.assert_allclose(paper.mass_matrix_aug(a), coupled.mass_matrix_aug(a))
    np.testing.assert_allclose(paper.h(a)[:3], coupled.h(a)[:3])
    assert not np.allclose(paper.h(a)[3:], coupled.h(a)[3:])
