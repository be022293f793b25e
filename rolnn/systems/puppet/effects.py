"""Counterfactual pairs of the puppet for the input-effect term (ours, :mod:`rolnn.core.effect`; issue: the puppet's
input map): states of the training runs, each run on twice for 0.1 s, under the run's own command and with the
wrist held still (u = 0), and what the command changed.

The simulation gives these pairs exactly (the same MuJoCo state run twice); a real robot would approximate them by
repeating commands from rest states. The training windows stay those of the paper (the 4 Hz recording
interpolated); the pairs are sampled every model step from the simulation. Cached under ``data/generated/`` by a
hash of their settings.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rolnn.core.effect import EffectPairs
from rolnn.paths import CACHE_ERRORS, cache_dir, cache_entry_lock, save_npz_atomically
from rolnn.systems.puppet.data import exciting_combos, run_command
from rolnn.systems.puppet.scene import Puppet, PuppetParams

EFFECTS_FORMAT_VERSION = 1


@dataclass(frozen=True)
class EffectSettings:
    """The pairs: ``starts`` states per data run (physics steps drawn uniformly by ``seed``), each run on for
    ``steps`` model steps of ``dt`` [s] (a multiple of the physics step), the effect taken at the steps ``at``.
    Default: 20 states per run, 25 steps of 4 ms (0.1 s), the effect every 20 ms."""

    starts: int = 20
    steps: int = 25
    dt: float = 0.004
    at: tuple[int, ...] = (5, 10, 15, 20, 25)
    seed: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.starts, int) and self.starts >= 1 and isinstance(self.steps, int) and self.steps >= 1):
            raise ValueError(f"starts and steps must be positive ints, got {self.starts!r}, {self.steps!r}")
        ratio = self.dt / PuppetParams().timestep
        if not (self.dt > 0 and abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1):
            raise ValueError(f"dt must be a positive multiple of the physics step {PuppetParams().timestep} s, "
                             f"got {self.dt}")
        if not self.at or list(self.at) != sorted(set(self.at)) or not (1 <= self.at[0] and self.at[-1] <= self.steps):
            raise ValueError(f"at must be increasing steps in 1..{self.steps}, got {self.at}")


def effect_pairs(settings: EffectSettings | None = None, *, duration: float = 10.0,
                 combos: list[tuple[int, int]] | None = None, exciting: int = 0, observe_bar: bool = False,
                 cache: bool = True, directory: Path | None = None, progress: bool = False) -> EffectPairs:
    """The counterfactual pairs of the data runs (the paper's 18 and ``exciting`` of each exciting kind, as in
    :func:`rolnn.systems.puppet.data.generate_puppet_dataset`; ``combos`` replaces the paper's): q0, qd0 (P, n)
    the simulation's observation at each start, u (P, S, 3) the run's command at each model step, dq (P, J, n) =
    q under the command - q under u = 0 at the steps ``at``; P = runs x ``starts``. Float32, cached."""
    s = settings or EffectSettings()
    combos = [tuple(c) for c in (combos if combos is not None else [(i, j) for i in range(3) for j in range(6)])]
    combos += exciting_combos(exciting)
    params = PuppetParams()
    record = {"settings": asdict(s), "duration": duration, "combos": combos, "params": params.to_dict(),
              "observe_bar": bool(observe_bar), "format": EFFECTS_FORMAT_VERSION}
    key = hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]
    path = (directory or cache_dir()) / f"puppet_effects_{key}.npz"
    names = ("q0", "qd0", "u", "dq")
    if not cache:
        return _as_pairs(_simulate_pairs(s, combos, duration, params, observe_bar, progress), s)
    with cache_entry_lock(path):
        if path.is_file():
            try:
                with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
                    if str(f["hash"]) != key:
                        raise ValueError("hash mismatch")
                    arrays = {k: f[k] for k in names}
                return _as_pairs(arrays, s)
            except CACHE_ERRORS as exc:
                warnings.warn(f"cached effect pairs {path.name} are unreadable or corrupt ({type(exc).__name__}: "
                              f"{exc}); regenerating them", RuntimeWarning, stacklevel=2)
        t0 = time.perf_counter()
        arrays = _simulate_pairs(s, combos, duration, params, observe_bar, progress)
        save_npz_atomically(path, {**record, "hash": key, "simulation_seconds": round(time.perf_counter() - t0, 2)},
                            hash=np.array(key), **arrays)
    return _as_pairs(arrays, s)


def _as_pairs(arrays: dict, s: EffectSettings) -> EffectPairs:
    tensors = {k: torch.as_tensor(np.asarray(arrays[k], dtype=np.float32)) for k in ("q0", "qd0", "u", "dq")}
    return EffectPairs(**tensors, at=tuple(s.at), dt=s.dt)


def _simulate_pairs(s: EffectSettings, combos: list, duration: float, params: PuppetParams, observe_bar: bool,
                    progress: bool) -> dict[str, np.ndarray]:
    puppet = Puppet(params, observe_bar=observe_bar)
    h = params.timestep
    ratio = int(round(s.dt / h))
    span = s.steps * ratio  # physics steps of one pair
    n_total = int(round(duration / h))
    if span >= n_total:
        raise ValueError(f"a pair of {s.steps} x {s.dt} s does not fit in a run of {duration} s")
    zero = np.zeros(3)
    out: dict[str, list] = {"q0": [], "qd0": [], "u": [], "dq": []}
    for r, combo in enumerate(tqdm(combos, desc="puppet effect pairs", disable=not progress)):
        cmd = run_command(combo, duration)
        run = puppet.simulate(cmd, duration, record_every=1, record_qpos=True)
        ks = np.sort(np.random.default_rng([s.seed, 4049, r]).integers(0, n_total - span, s.starts))
        for k in ks:
            t0 = k * h
            start = (run.meta["qpos"][k], run.meta["qvel"][k])
            # sample j of an arm: the state after j * ratio physics steps (an observation after mj_step shows the
            # kinematics at that step's start, one physics step behind: sample 1 + j * ratio for j >= 1)
            arms = [puppet.simulate(lambda t, q, qd, t0=t0, cmd=cmd: cmd(t0 + t, q, qd), (span + 2) * h, initial=start),
                    puppet.simulate(lambda t, q, qd: zero, (span + 2) * h, initial=start)]
            rows = [1 + j * ratio for j in s.at]
            out["q0"].append(arms[0].q[0])
            out["qd0"].append(arms[0].qd[0])
            out["u"].append(arms[0].tau[: span: ratio])
            out["dq"].append(arms[0].q[rows] - arms[1].q[rows])
    return {k: np.stack(v) for k, v in out.items()}
