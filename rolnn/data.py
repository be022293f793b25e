"""Training and test data of the augmented pendulum (App. datasets-models-pendulum).

A data set is a set of unforced, regulation and sine-tracking runs from random initial states,
with torques from the PD+ law (eq. pd_ff_controllaw) with the exact analytic model. It is fully
determined by a :class:`rolnn.config.DataSettings` and the system parameters, and cached as a
compressed ``.npz`` (plus a JSON of metadata) under ``data/generated/`` keyed by a hash of both.
A cache file that fails to load or does not match its hash is regenerated, never used.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
import zipfile
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rolnn import __version__
from rolnn.config import DATA_GAINS, DataSettings, PendulumParams, SamplingRanges
from rolnn.control import AugmentedPDPlus
from rolnn.paths import cache_dir
from rolnn.references import ConstantReference, Reference, SineReference
from rolnn.systems.base import Trajectory
from rolnn.systems.pendulum import AugmentedPendulum

DATA_FORMAT_VERSION = 2
_ARRAYS = ("q", "qd", "qdd", "tau", "q_aug", "qd_aug")
_CACHE_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error, json.JSONDecodeError)
"""What reading a damaged cache file can raise (a bit flip in a compressed array raises zlib.error)."""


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
class Dataset:
    """Runs sampled at ``t`` (K,): arrays ``q, qd, qdd, tau, q_aug, qd_aug`` of shape (N, K, 15)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    q_aug: np.ndarray
    qd_aug: np.ndarray
    kind: np.ndarray
    settings: DataSettings
    meta: dict = field(default_factory=dict)

    @property
    def n_trajectories(self) -> int:
        return int(self.q.shape[0])

    def trajectory(self, i: int) -> Trajectory:
        return Trajectory(t=self.t, q=self.q[i], qd=self.qd[i], qdd=self.qdd[i], tau=self.tau[i],
                          q_aug=self.q_aug[i], qd_aug=self.qd_aug[i], meta={"kind": str(self.kind[i])})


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
    ctrl = None if ref is None else AugmentedPDPlus(system, *DATA_GAINS[spec.kind], ref)
    q0, qd0 = system.from_aug(spec.q0_aug, spec.qd0_aug)
    return system.simulate(q0, qd0, ctrl, duration=duration, dt=dt)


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
    except _CACHE_ERRORS as exc:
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

    ``workers`` processes (default: min(2, cpus)) simulate the runs; results do not depend on it.
    """
    if not isinstance(settings, DataSettings):
        raise TypeError(f"settings must be a rolnn.config.DataSettings, got {type(settings).__name__}")
    params = params if params is not None else PendulumParams()
    key = settings_hash(settings, params)
    path = cache_path(settings, params, directory)
    if cache and path.is_file():
        ds = _load_cached(path, key, settings)
        if ds is not None:
            return ds

    specs = plan(settings)
    workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    jobs = [(params.to_dict(), s, settings.duration, settings.dt) for s in specs]
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc=f"pendulum data ({len(jobs)} runs)", disable=not progress)
    trajs: list[Trajectory] = []
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("fork")) as pool:
            for traj in pool.map(_worker, jobs):
                trajs.append(traj)
                bar.update()
    else:
        for job in jobs:
            trajs.append(_worker(job))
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
    ds = Dataset(t=trajs[0].t, kind=kinds, settings=settings, meta=meta, **arrays)
    if cache:
        _save(path, ds, key)
    return ds


def _save(path: Path, ds: Dataset, key: str) -> None:
    """Write atomically: a partial file never carries the final name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, t=ds.t, kind=ds.kind, hash=np.array(key), **{a: getattr(ds, a) for a in _ARRAYS})
    path.with_suffix(".json").write_text(json.dumps(ds.meta, indent=2, default=list))
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- the puppet (App. datasets-models)
PUPPET_FORMAT_VERSION = 2
NATIVE_STRIDE = 5  # the "native" comparison copy: every 5th physics step (100 Hz), float32


def _hermite(t_src: np.ndarray, y: np.ndarray, yd: np.ndarray, t_dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C1 cubic Hermite interpolation of samples y (K, m) with slopes yd (K, m): values and derivatives at t_dst."""
    k = np.clip(np.searchsorted(t_src, t_dst, side="right") - 1, 0, len(t_src) - 2)
    h = (t_src[k + 1] - t_src[k])[:, None]
    s = (t_dst[:, None] - t_src[k][:, None]) / h
    y0, y1, d0, d1 = y[k], y[k + 1], yd[k] * h, yd[k + 1] * h
    val = (2 * s**3 - 3 * s**2 + 1) * y0 + (s**3 - 2 * s**2 + s) * d0 + (-2 * s**3 + 3 * s**2) * y1 + (s**3 - s**2) * d1
    der = ((6 * s**2 - 6 * s) * (y0 - y1) + (3 * s**2 - 4 * s + 1) * d0 + (3 * s**2 - 2 * s) * d1) / h
    return val, der


@dataclass
class PuppetDataset:
    """The command runs (3 directions x 6 speed profiles) of the simulated puppet, as the camera would record
    them (``t_rec`` (K,), ``q_rec``, ``qd_rec`` (N, K, 351), ``u_rec`` (N, K, 3) at ``record_hz``) and a
    100 Hz float32 copy of the simulation for comparison (``*_native``). :meth:`interpolate` gives the
    training-rate signal (App. datasets-models: the 4 Hz data interpolated to dt = 1e-3)."""

    t_rec: np.ndarray
    q_rec: np.ndarray
    qd_rec: np.ndarray
    u_rec: np.ndarray
    t_native: np.ndarray
    q_native: np.ndarray
    qd_native: np.ndarray
    u_native: np.ndarray
    combos: np.ndarray
    meta: dict = field(default_factory=dict)

    def interpolate(self, t: np.ndarray, runs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd (R, T, 351) by cubic Hermite interpolation of the recording, and u (R, T, 3) from the commands
        (known exactly: they are ours), at times t (T,)."""
        runs = np.arange(self.q_rec.shape[0]) if runs is None else np.asarray(runs)
        t = np.asarray(t, dtype=float)
        if t.min() < self.t_rec[0] or t.max() > self.t_rec[-1]:
            raise ValueError(f"times must lie in [{self.t_rec[0]}, {self.t_rec[-1]}] s")
        out = [_hermite(self.t_rec, self.q_rec[r], self.qd_rec[r], t) for r in runs]
        k = np.minimum(np.searchsorted(self.t_native, t, side="right") - 1, len(self.t_native) - 1)
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), self.u_native[runs][:, k].astype(float)


def _check_puppet_arrays(arrays: dict, n_runs: int, duration: float, record_hz: float, params: object) -> None:
    """Shapes and finiteness of a cached puppet data set (a file cut short keeps its hash but not its shape)."""
    k_rec = arrays["t_rec"].shape[0]
    k_native = arrays["t_native"].shape[0]
    expect_native = int(round(duration / (params.timestep * NATIVE_STRIDE)))
    expect_rec = int(np.ceil(expect_native / int(round(1.0 / (record_hz * params.timestep * NATIVE_STRIDE)))))
    if k_native != expect_native or k_rec != expect_rec:
        raise ValueError(f"time grids of {k_rec} / {k_native} samples, expected {expect_rec} / {expect_native}")
    for name, k in (("q_rec", k_rec), ("qd_rec", k_rec), ("u_rec", k_rec), ("q_native", k_native),
                    ("qd_native", k_native), ("u_native", k_native)):
        a = arrays[name]
        if a.ndim != 3 or a.shape[:2] != (n_runs, k) or not np.all(np.isfinite(a)):
            raise ValueError(f"{name} has shape {a.shape} or non-finite values (expected ({n_runs}, {k}, ...))")
    if arrays["combos"].shape != (n_runs, 2):
        raise ValueError(f"combos has shape {arrays['combos'].shape}, expected ({n_runs}, 2)")


def generate_puppet_dataset(duration: float = 10.0, record_hz: float = 4.0,
                            combos: list[tuple[int, int]] | None = None, *, cache: bool = True,
                            directory: Path | None = None, progress: bool = True) -> PuppetDataset:
    """Simulate the command runs u = s_j(t) V_i from the settled pose and record them at ``record_hz`` (the paper's
    camera rate, 4 Hz). Cached under data/generated by a hash of the settings."""
    from rolnn.systems.puppet import Puppet, PuppetParams, command

    combos = combos if combos is not None else [(i, j) for i in range(3) for j in range(6)]
    if not (duration > 0 and record_hz > 0):
        raise ValueError(f"need duration > 0 and record_hz > 0; got {duration}, {record_hz}")
    params = PuppetParams()
    key_blob = json.dumps({"duration": duration, "record_hz": record_hz, "combos": combos,
                           "params": params.to_dict(), "format": PUPPET_FORMAT_VERSION}, sort_keys=True)
    key = hashlib.sha256(key_blob.encode()).hexdigest()[:16]
    path = (directory or cache_dir()) / f"puppet_{key}.npz"
    names = ("t_rec", "q_rec", "qd_rec", "u_rec", "t_native", "q_native", "qd_native", "u_native", "combos")
    if cache and path.is_file():
        try:
            with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
                arrays = {k: f[k] for k in names}
                if str(f["hash"]) != key:
                    raise ValueError("hash mismatch")
            _check_puppet_arrays(arrays, len(combos), duration, record_hz, params)
            return PuppetDataset(**arrays, meta=json.loads(path.with_suffix(".json").read_text()))
        except _CACHE_ERRORS as exc:
            warnings.warn(f"cached puppet data {path.name} is unreadable or corrupt ({type(exc).__name__}: {exc}); "
                          "regenerating it", RuntimeWarning, stacklevel=2)
    puppet = Puppet(params)
    t0 = time.perf_counter()
    runs = [puppet.simulate(command(i, j), duration, record_every=NATIVE_STRIDE)
            for i, j in tqdm(combos, desc="puppet data", disable=not progress)]
    seconds = time.perf_counter() - t0
    tn = runs[0].t
    stride = int(round(1.0 / (record_hz * params.timestep * NATIVE_STRIDE)))
    rec = slice(0, None, stride)
    ds = PuppetDataset(
        t_rec=tn[rec], q_rec=np.stack([r.q[rec] for r in runs]), qd_rec=np.stack([r.qd[rec] for r in runs]),
        u_rec=np.stack([r.tau[rec] for r in runs]), t_native=tn,
        q_native=np.stack([r.q for r in runs]).astype(np.float32),
        qd_native=np.stack([r.qd for r in runs]).astype(np.float32),
        u_native=np.stack([r.tau for r in runs]).astype(np.float32), combos=np.asarray(combos),
        meta={"hash": key, "simulation_seconds": round(seconds, 2), "record_hz": record_hz, "duration": duration,
              "native_hz": 1.0 / (params.timestep * NATIVE_STRIDE), "params": params.to_dict(),
              "rolnn_version": __version__})
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez_compressed(tmp, hash=np.array(key), **{k: getattr(ds, k) for k in names})
        path.with_suffix(".json").write_text(json.dumps(ds.meta, indent=2))
        os.replace(tmp, path)
    return ds
