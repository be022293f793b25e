"""Training and test data of the augmented pendulum (App. datasets-models-pendulum).

A data set is a set of unforced, regulation and sine-tracking runs from random initial states,
with torques from the PD+ law (eq. pd_ff_controllaw) with the exact analytic model. It is fully
determined by a :class:`rolnn.systems.pendulum.config.DataSettings` and the system parameters, and cached as a
compressed ``.npz`` (plus a JSON of metadata) under ``data/generated/`` keyed by a hash of both.
A cache file that fails to load or does not match its hash is regenerated, never used.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import current_process, get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rolnn import __version__
from rolnn.control import ConstantReference, Diverged, Reference, SineReference, make_controller
from rolnn.paths import CACHE_ERRORS, cache_dir, cache_entry_lock, save_npz_atomically
from rolnn.systems.base import RunSet, Trajectory
from rolnn.systems.pendulum import controllers as _registers  # noqa: F401 - registers augmented_pd_plus
from rolnn.systems.pendulum.config import DATA_GAINS, DataSettings, PendulumParams, SamplingRanges
from rolnn.systems.pendulum.mechanics import AugmentedPendulum

DATA_FORMAT_VERSION = 2


_ARRAYS = ("q", "qd", "qdd", "tau", "q_aug", "qd_aug")




@dataclass(frozen=True)
class TrajectorySpec:
    """Everything that defines one run: kind, augmented initial state, reference parameters."""

    kind: str
    q0_aug: np.ndarray
    qd0_aug: np.ndarray
    q_d_aug: np.ndarray | None = None  # regulation set point
    amplitude: np.ndarray | None = None  # sine tracking
    frequency: np.ndarray | None = None


@dataclass
class Dataset(RunSet):
    """Runs sampled at ``t`` (K,): arrays ``q, qd, qdd, tau, q_aug, qd_aug`` of shape (N, K, 15) (a
    :class:`rolnn.systems.base.RunSet`), with the settings that generated them and their metadata."""

    settings: DataSettings
    meta: dict = field(default_factory=dict)


def sample_initial_state(rng: np.random.Generator, ranges: SamplingRanges) -> tuple[np.ndarray, np.ndarray]:
    """Uniform initial (q_aug, qd_aug) in the ranges of App. datasets-models-pendulum, each (15,)."""
    q = np.concatenate([rng.uniform(-ranges.q_pend0, ranges.q_pend0, 3), rng.uniform(-ranges.q_ms0, ranges.q_ms0, 12)])
    qd = np.concatenate([rng.uniform(-ranges.qd_pend0, ranges.qd_pend0, 3),
                         rng.uniform(-ranges.qd_ms0, ranges.qd_ms0, 12)])
    return q, qd


def plan(settings: DataSettings) -> list[TrajectorySpec]:
    """The runs of a data set, deterministic from ``settings.seed`` (one child seed per run)."""
    r = settings.ranges
    kinds = ["unforced"] * settings.n_unforced + ["regulation"] * settings.n_regulation
    kinds += ["tracking"] * settings.n_tracking
    specs = []
    for kind, seq in zip(kinds, np.random.SeedSequence(settings.seed).spawn(len(kinds)), strict=True):
        rng = np.random.default_rng(seq)
        q0, qd0 = sample_initial_state(rng, r)
        if kind == "unforced":
            specs.append(TrajectorySpec(kind, q0, qd0))
        elif kind == "regulation":
            q_d, _ = sample_initial_state(rng, r)
            specs.append(TrajectorySpec(kind, q0, qd0, q_d_aug=q_d))
        else:
            amp = np.concatenate([rng.uniform(*r.sine_amp_pend, 3), rng.uniform(*r.sine_amp_ms, 12)])
            freq = np.concatenate([rng.uniform(*r.sine_freq_pend, 3), rng.uniform(*r.sine_freq_ms, 12)])
            specs.append(TrajectorySpec(kind, q0, qd0, amplitude=amp, frequency=freq))
    return specs


def reference_for(spec: TrajectorySpec) -> Reference | None:
    """The reference of a run in augmented coordinates (None for unforced runs)."""
    if spec.kind == "unforced":
        return None
    if spec.kind == "regulation":
        return ConstantReference(spec.q_d_aug)
    return SineReference.through(spec.q0_aug, spec.amplitude, spec.frequency)


def simulate_spec(system: AugmentedPendulum, spec: TrajectorySpec, duration: float, dt: float) -> Trajectory:
    """Run one spec: PD+ with the exact model in augmented coordinates and the scenario's gains
    (config.DATA_GAINS) for controlled runs."""
    ref = reference_for(spec)
    ctrl = None if ref is None else make_controller("augmented_pd_plus", ref, *DATA_GAINS[spec.kind], system=system)
    q0, qd0 = system.from_aug(spec.q0_aug, spec.qd0_aug)
    return system.simulate(ctrl, duration=duration, dt=dt, initial=(q0, qd0))


_WORKER_SYSTEM: dict[str, AugmentedPendulum] = {}


def _worker(args: tuple[dict, TrajectorySpec, float, float]) -> Trajectory:
    params, spec, duration, dt = args
    key = json.dumps(params, sort_keys=True)
    if key not in _WORKER_SYSTEM:
        _WORKER_SYSTEM[key] = AugmentedPendulum(PendulumParams(**params))
    traj = simulate_spec(_WORKER_SYSTEM[key], spec, duration, dt)
    traj.qdd_aug = None  # not needed downstream; keep the transfer small
    return traj


def settings_hash(settings: DataSettings, params: PendulumParams) -> str:
    """sha256 (16 hex digits) of the canonical JSON of the settings, parameters and data format."""
    blob = json.dumps({"settings": settings.to_dict(), "params": params.to_dict(), "format": DATA_FORMAT_VERSION},
                      sort_keys=True, default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cache_path(settings: DataSettings, params: PendulumParams, directory: Path | None = None) -> Path:
    return (directory or cache_dir()) / f"pendulum_{settings_hash(settings, params)}.npz"


def _load_cached(path: Path, key: str, settings: DataSettings) -> Dataset | None:
    """Load and verify a cache file; None (with a warning) if it is missing parts or corrupt."""
    meta_path = path.with_suffix(".json")
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
            arrays = {k: f[k] for k in (*_ARRAYS, "t", "kind", "hash")}
        meta = json.loads(meta_path.read_text())
        n, k_len = settings.n_trajectories, int(round(settings.duration / settings.dt))
        ok = str(arrays["hash"]) == key and meta.get("hash") == key
        ok = ok and all(arrays[a].shape == (n, k_len, 15) and np.all(np.isfinite(arrays[a])) for a in _ARRAYS)
        ok = ok and arrays["t"].shape == (k_len,)
        if not ok:
            raise ValueError("contents do not match the settings hash or expected shapes")
    except CACHE_ERRORS as exc:
        warnings.warn(f"cached data set {path.name} is unreadable or corrupt ({type(exc).__name__}: {exc}); "
                      "regenerating it", RuntimeWarning, stacklevel=3)
        return None
    kinds = arrays.pop("kind").astype(str)
    arrays.pop("hash")
    return Dataset(kind=kinds, settings=settings, meta=meta, **arrays)


def generate_dataset(
    settings: DataSettings,
    params: PendulumParams | None = None,
    *,
    cache: bool = True,
    directory: Path | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> Dataset:
    """Generate (or load from the cache) the data set of ``settings``.

    ``workers`` processes (default: min(2, cpus)) simulate the runs (one process: the runs of a kind stepped
    together, :meth:`AugmentedPendulum.simulate_many`); results do not depend on it (to round-off).
    """
    if not isinstance(settings, DataSettings):
        raise TypeError(f"settings must be a rolnn.systems.pendulum.config.DataSettings, got {type(settings).__name__}")
    params = params if params is not None else PendulumParams()
    key = settings_hash(settings, params)
    if not cache:
        return _simulate(settings, params, key, workers, progress)
    path = cache_path(settings, params, directory)
    with cache_entry_lock(path):  # a second process asking for the same data waits and reads it
        if path.is_file():
            ds = _load_cached(path, key, settings)
            if ds is not None:
                return ds
        ds = _simulate(settings, params, key, workers, progress)
        _save(path, ds, key)
    return ds


def _simulate(settings: DataSettings, params: PendulumParams, key: str, workers: int | None,
              progress: bool) -> Dataset:
    """The runs of ``settings``, simulated on ``workers`` processes."""
    specs = plan(settings)
    workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    if workers > 1 and current_process().daemon:
        workers = 1  # inside a Dask or multiprocessing worker (daemonic: it may not start processes of its own)
    jobs = [(params.to_dict(), s, settings.duration, settings.dt) for s in specs]
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc=f"pendulum data ({len(jobs)} runs)", disable=not progress)
    trajs: list[Trajectory] = []
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("fork")) as pool:
            for traj in pool.map(_worker, jobs):
                trajs.append(traj)
                bar.update()
    else:  # one process: the runs of each kind stepped together (simulate_many), the numbers of one at a time
        system = AugmentedPendulum(params)
        trajs = [None] * len(specs)
        for forced in (False, True):
            idx = [i for i, s in enumerate(specs) if (reference_for(s) is not None) == forced]
            if not idx:
                continue
            ctrls = [make_controller("augmented_pd_plus", reference_for(specs[i]), *DATA_GAINS[specs[i].kind],
                                     system=system) if forced else None for i in idx]
            runs, why = system.simulate_many(ctrls, settings.duration,
                                             [system.from_aug(specs[i].q0_aug, specs[i].qd0_aug) for i in idx],
                                             dt=settings.dt)
            for i, traj, reason in zip(idx, runs, why, strict=True):
                if traj is None:
                    raise Diverged(f"data run {i} ({specs[i].kind}) diverged: {reason}")
                traj.qdd_aug = None
                trajs[i] = traj
                bar.update()
    bar.close()
    elapsed = time.perf_counter() - t0

    arrays = {a: np.stack([getattr(tr, a) for tr in trajs]) for a in _ARRAYS}
    kinds = np.array([s.kind for s in specs])
    meta = {
        "hash": key,
        "settings": settings.to_dict(),
        "params": params.to_dict(),
        "data_gains": {k: {"Kp": list(kp), "Kd": list(kd)} for k, (kp, kd) in DATA_GAINS.items()},
        "rolnn_version": __version__,
        "format": DATA_FORMAT_VERSION,
        "generation_seconds": round(elapsed, 3),
        "workers": workers,
    }
    return Dataset(t=trajs[0].t, kind=kinds, settings=settings, meta=meta, **arrays)


def _save(path: Path, ds: Dataset, key: str) -> None:
    """Write atomically (:func:`rolnn.paths.save_npz_atomically`): a partial file never carries the final name."""
    save_npz_atomically(path, ds.meta, t=ds.t, kind=ds.kind, hash=np.array(key),
                        **{a: getattr(ds, a) for a in _ARRAYS})
