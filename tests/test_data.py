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
    # one process steps the runs of a kind together (their controllers batched): the same runs to round-off
    again = generate_dataset(SMALL, directory=tmp_path / "other", progress=False, workers=1)
    for name in ("q", "qd", "qdd", "tau", "q_aug", "qd_aug"):
        x = getattr(ds, name)
        np.testing.assert_allclose(getattr(again, name), x, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()))
    np.testing.assert_array_equal(again.q, generate_dataset(SMALL, directory=tmp_path / "third", progress=False,
                                                            workers=1).q)  # and deterministic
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


_RACE = """
import sys, time
from pathlib import Path
from rolnn.systems.pendulum import data
from rolnn.systems.pendulum.config import DataSettings
calls = []
simulate = data._simulate
data._simulate = lambda *a, **k: calls.append(1) or simulate(*a, **k)
go = Path(sys.argv[1]) / "go"
while not go.exists():
    time.sleep(0.01)
ds = data.generate_dataset(DataSettings(n_unforced=1, n_regulation=1, n_tracking=0, duration=0.5, seed=5),
                           directory=Path(sys.argv[1]), workers=1, progress=False)
print(len(calls), float(ds.q.sum()))
"""


@pytest.mark.slow
def test_two_processes_asking_for_the_same_data_build_it_once(tmp_path):
    """Two real processes ask for one uncached data set at the same moment: one simulates and writes it, the other
    waits on the entry's lock and reads it (before the lock, both simulated and one crashed on the shared
    temporary file)."""
    import subprocess
    import sys

    procs = [subprocess.Popen([sys.executable, "-c", _RACE, str(tmp_path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    time.sleep(3.0)  # both have imported and wait for the start
    (tmp_path / "go").touch()
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    counts, sums = zip(*[(int(o[0].split()[0]), float(o[0].split()[1])) for o in outs], strict=True)
    assert sorted(counts) == [0, 1] and sums[0] == sums[1]
    assert not list(tmp_path.glob("*.tmp*"))  # no temporary file left behind


def _in_a_daemon(directory: str, queue: object) -> None:
    ds = generate_dataset(SMALL, directory=__import__("pathlib").Path(directory), progress=False, workers=2)
    queue.put(ds.q.shape)


def test_generation_inside_a_daemonic_worker_simulates_in_it(tmp_path):
    """A Dask worker (a daemonic process) may not start a process pool: the data of a fresh machine is simulated
    in the worker itself, the same data (the fresh-checkout failure of `recipes converge`, December 2026)."""
    from multiprocessing import get_context

    ctx = get_context("fork")
    queue = ctx.Queue()
    p = ctx.Process(target=_in_a_daemon, args=(str(tmp_path / "d"), queue), daemon=True)
    p.start()
    shape = queue.get(timeout=120)
    p.join(timeout=60)
    assert p.exitcode == 0 and shape == (3, 200, 15)
    here = generate_dataset(SMALL, directory=tmp_path / "h", progress=False, workers=2)
    there = generate_dataset(SMALL, directory=tmp_path / "d", progress=False, workers=1)  # the worker's cache
    np.testing.assert_allclose(there.q, here.q, rtol=0, atol=1e-12)  # one process: runs stepped together
