"""Data generation: deterministic, cached by hash, corrupt caches regenerated, paper ranges."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rolnn.systems.pendulum.config import DATA_GAINS, TRAIN_SET, DataSettings, PendulumParams, SamplingRanges
from rolnn.systems.pendulum.data import cache_path, generate_dataset, plan, settings_hash

SMALL = DataSettings(n_unforced=1, n_regulation=1, n_tracking=1, duration=0.2, seed=3)


def test_generation_is_deterministic_and_cached(tmp_path):
    ds = generate_dataset(SMALL, directory=tmp_path, progress=False, workers=2)
    assert ds.q.shape == (3, 200, 15) and ds.t.shape == (200,)
    assert list(ds.kind) == ["unforced", "regulation", "tracking"]
    assert np.all(ds.tau[0] == 0) and np.abs(ds.tau[1]).max() > 0
    again = generate_dataset(SMALL, directory=tmp_path / "other", progress=False, workers=1)
    for name in ("q", "qd", "qdd", "tau", "q_aug", "qd_aug"):
        np.testing.assert_array_equal(getattr(ds, name), getattr(again, name))
    t0 = time.perf_counter()
    cached = generate_dataset(SMALL, directory=tmp_path, progress=False)
    assert time.perf_counter() - t0 < 1.0
    np.testing.assert_array_equal(cached.q, ds.q)
    assert cached.meta["hash"] == settings_hash(SMALL, PendulumParams())
    assert cached.meta["data_gains"]["regulation"]["Kp"] == list(DATA_GAINS["regulation"][0])


def test_corrupt_cache_is_regenerated(tmp_path):
    ds = generate_dataset(SMALL, directory=tmp_path, progress=False)
    path = cache_path(SMALL, PendulumParams(), tmp_path)
    path.write_bytes(path.read_bytes()[:1000])  # truncated file
    with pytest.warns(RuntimeWarning, match="corrupt"):
        again = generate_dataset(SMALL, directory=tmp_path, progress=False)
    np.testing.assert_array_equal(again.q, ds.q)
    generate_dataset(SMALL, directory=tmp_path, progress=False)  # and the rewritten cache is valid


def test_hash_depends_on_settings_and_params():
    base = settings_hash(SMALL, PendulumParams())
    assert settings_hash(DataSettings(**{**SMALL.__dict__, "seed": 4}), PendulumParams()) != base
    assert settings_hash(SMALL, PendulumParams(eps=0.3)) != base


def test_plan_respects_paper_ranges():
    r = SamplingRanges()
    specs = plan(TRAIN_SET)
    assert [s.kind for s in specs].count("tracking") == 10 and len(specs) == 30
    q0 = np.stack([s.q0_aug for s in specs])
    qd0 = np.stack([s.qd0_aug for s in specs])
    assert np.abs(q0[:, :3]).max() <= r.q_pend0 and np.abs(q0[:, 3:]).max() <= r.q_ms0
    assert np.abs(qd0[:, :3]).max() <= r.qd_pend0 and np.abs(qd0[:, 3:]).max() <= r.qd_ms0
    amps = np.stack([s.amplitude for s in specs if s.kind == "tracking"])
    assert amps[:, :3].min() >= r.sine_amp_pend[0] and amps[:, :3].max() <= r.sine_amp_pend[1]
    # a different seed gives different runs
    assert not np.allclose(plan(DataSettings(seed=1))[0].q0_aug, specs[0].q0_aug)
