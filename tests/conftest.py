from __future__ import annotations

import os

# tiny problems gain nothing from threads, and oversubscribed OpenMP threads slow everything else down; numba
# reads its thread count once, at import (an idle numba thread spins: see CONTRIBUTING, Threads)
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from rolnn.systems.pendulum.config import pendulum_params
from rolnn.systems.pendulum.mechanics import AugmentedPendulum

torch.set_num_threads(1)


@pytest.fixture
def rng() -> np.random.Generator:
    """A fixed-seed generator: every test is deterministic."""
    return np.random.default_rng(12345)


@pytest.fixture(scope="session", params=["paper", "coupled"])
def pendulum(request) -> AugmentedPendulum:
    """Both variants of DESIGN section 3: every physics test runs on each."""
    return AugmentedPendulum(pendulum_params(request.param))


def random_aug_state(rng: np.random.Generator, n: int = 15) -> tuple[np.ndarray, np.ndarray]:
    """A state well inside the operating range: pendulum ~1 rad, mesh ~1 cm."""
    a = np.concatenate([rng.uniform(-1.5, 1.5, 3), rng.uniform(-0.02, 0.02, n - 3)])
    ad = np.concatenate([rng.uniform(-2.0, 2.0, 3), rng.uniform(-0.05, 0.05, n - 3)])
    return a, ad
