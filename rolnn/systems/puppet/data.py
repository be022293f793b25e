"""The command runs of the simulated puppet (App. datasets-models): 3 directions x 6 speed profiles from the settled
pose, recorded at the camera's 4 Hz (or another rate) with a 100 Hz copy for comparison, and interpolated to the
training grid. Cached under ``data/generated/`` by a hash of the settings; a damaged cache file is regenerated.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rolnn import __version__
from rolnn.paths import CACHE_ERRORS, cache_dir, cache_entry_lock, save_npz_atomically
from rolnn.systems.puppet.commands import EXCITING_KINDS, exciting_command
from rolnn.systems.puppet.scene import Puppet, PuppetParams, command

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
    them (``t_rec`` (K,), ``q_rec``, ``qd_rec`` (N, K, n) with n = 351, or 360 with the bar points, ``u_rec``
    (N, K, 3) at ``record_hz``) and a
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
        """q, qd (R, T, n) by cubic Hermite interpolation of the recording, and u (R, T, 3) from the commands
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


def exciting_combos(n_per_kind: int) -> list[tuple[int, int]]:
    """The combos of ``n_per_kind`` exciting runs of each kind (:mod:`rolnn.systems.puppet.commands`): (-1, seed)
    for the random steps, (-2, seed) for the multisines, seeds 0 .. n_per_kind - 1."""
    return [(-1 - k, seed) for k in range(len(EXCITING_KINDS)) for seed in range(n_per_kind)]


def run_command(combo: tuple[int, int], duration: float) -> callable:
    """The command of a data run: the paper's u = s_j(t) V_i for (i, j) with i >= 0, an exciting command for
    (-1, seed) (steps) or (-2, seed) (multisine)."""
    i, j = int(combo[0]), int(combo[1])
    if i >= 0:
        return command(i, j)
    if -i > len(EXCITING_KINDS):
        raise ValueError(f"no command for combo {combo}: directions 0..2 or -1 (steps), -2 (multisine)")
    return exciting_command(EXCITING_KINDS[-1 - i], j, duration)


def generate_puppet_dataset(duration: float = 10.0, record_hz: float = 4.0,
                            combos: list[tuple[int, int]] | None = None, *, cache: bool = True,
                            directory: Path | None = None, progress: bool = True,
                            observe_bar: bool = False, exciting: int = 0) -> PuppetDataset:
    """Simulate the command runs u = s_j(t) V_i from the settled pose and record them at ``record_hz`` (the paper's
    camera rate, 4 Hz). ``observe_bar``: q also holds the 3 bar points (``Puppet(observe_bar=True)``, issue H1).
    ``exciting``: that many runs of each exciting command kind (:func:`exciting_combos`) after the paper's runs.
    Cached under data/generated by a hash of the settings."""
    combos = combos if combos is not None else [(i, j) for i in range(3) for j in range(6)]
    if not (isinstance(exciting, int) and exciting >= 0):
        raise ValueError(f"exciting must be a number of runs per kind >= 0, got {exciting!r}")
    combos = [tuple(c) for c in combos] + exciting_combos(exciting)
    if not (duration > 0 and record_hz > 0):
        raise ValueError(f"need duration > 0 and record_hz > 0; got {duration}, {record_hz}")
    params = PuppetParams()
    record = {"duration": duration, "record_hz": record_hz, "combos": combos, "params": params.to_dict(),
              "format": PUPPET_FORMAT_VERSION}
    if observe_bar:  # only then: the default data keep their cache key
        record["observe_bar"] = True
    key_blob = json.dumps(record, sort_keys=True)
    key = hashlib.sha256(key_blob.encode()).hexdigest()[:16]
    path = (directory or cache_dir()) / f"puppet_{key}.npz"
    names = ("t_rec", "q_rec", "qd_rec", "u_rec", "t_native", "q_native", "qd_native", "u_native", "combos")
    if not cache:
        return _simulate_puppet(combos, duration, record_hz, params, observe_bar, key, progress)
    with cache_entry_lock(path):  # a second process asking for the same data waits and reads it
        if path.is_file():
            ds = _load_puppet_cache(path, key, names, combos, duration, record_hz, params)
            if ds is not None:
                return ds
        ds = _simulate_puppet(combos, duration, record_hz, params, observe_bar, key, progress)
        save_npz_atomically(path, ds.meta, hash=np.array(key), **{k: getattr(ds, k) for k in names})
    return ds


def _load_puppet_cache(path: Path, key: str, names: tuple[str, ...], combos: list, duration: float,
                       record_hz: float, params: PuppetParams) -> PuppetDataset | None:
    """The cached data set at ``path`` if it is readable and of these settings, else None (with a warning)."""
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
            arrays = {k: f[k] for k in names}
            if str(f["hash"]) != key:
                raise ValueError("hash mismatch")
        _check_puppet_arrays(arrays, len(combos), duration, record_hz, params)
        return PuppetDataset(**arrays, meta=json.loads(path.with_suffix(".json").read_text()))
    except CACHE_ERRORS as exc:
        warnings.warn(f"cached puppet data {path.name} is unreadable or corrupt ({type(exc).__name__}: {exc}); "
                      "regenerating it", RuntimeWarning, stacklevel=3)
    return None


def _simulate_puppet(combos: list, duration: float, record_hz: float, params: PuppetParams, observe_bar: bool,
                     key: str, progress: bool) -> PuppetDataset:
    """The runs of the puppet data set, simulated."""
    puppet = Puppet(params, observe_bar=observe_bar)
    t0 = time.perf_counter()
    runs = [puppet.simulate(run_command(c, duration), duration, record_every=NATIVE_STRIDE)
            for c in tqdm(combos, desc="puppet data", disable=not progress)]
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
              "observe_bar": bool(observe_bar),
              "rolnn_version": __version__})
    return ds
