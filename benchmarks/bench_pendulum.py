"""Benchmark of the foundation (not a timed test): prints ratios measured in one run.

1. generating the full 30-trajectory training set of App. datasets-models-pendulum (target < 20 s);
2. the overhead of ``AugmentedPendulum.simulate`` with a PD controller, as a ratio to a raw
   ``mj_step`` loop of the same model (target < 5x).

Writes ``results/bench_pendulum.json``. Run with ``make bench``.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
from timing import best_of

from rolnn.control import PD, ConstantReference
from rolnn.paths import results_dir
from rolnn.systems.pendulum.config import REG_PD_KD, REG_PD_KP, TRAIN_SET
from rolnn.systems.pendulum.data import generate_dataset
from rolnn.systems.pendulum.mechanics import AugmentedPendulum


def main() -> None:
    system = AugmentedPendulum()
    n_steps = 5000
    q0 = system.h(np.r_[0.5, -0.3, 0.2, np.full(12, 0.005)])

    def raw() -> None:
        d = mujoco.MjData(system.mj_model)
        d.qpos[:] = system.h_inv(q0)
        for _ in range(n_steps):
            mujoco.mj_step(system.mj_model, d)

    ctrl = PD(REG_PD_KP, REG_PD_KD, ConstantReference(np.zeros(15)))
    t_raw = best_of(raw)
    t_unforced = best_of(lambda: system.simulate(None, duration=n_steps * 1e-3, initial=(q0, np.zeros(15))))
    t_pd = best_of(lambda: system.simulate(ctrl, duration=n_steps * 1e-3, initial=(q0, np.zeros(15))))

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ds = generate_dataset(TRAIN_SET, directory=Path(tmp), progress=False)
        t_data = time.perf_counter() - t0
        t_gen = ds.meta["generation_seconds"]
        t0 = time.perf_counter()
        generate_dataset(TRAIN_SET, directory=Path(tmp), progress=False)
        t_cached = time.perf_counter() - t0

    out = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
        "raw_mj_step_us": 1e6 * t_raw / n_steps,
        "simulate_unforced_us_per_step": 1e6 * t_unforced / n_steps,
        "simulate_pd_us_per_step": 1e6 * t_pd / n_steps,
        "simulate_pd_over_raw": t_pd / t_raw,
        "simulate_unforced_over_raw": t_unforced / t_raw,
        "train_set_generation_s": t_gen,
        "train_set_generation_and_save_s": t_data,
        "train_set_cached_load_s": t_cached,
        "train_set_workers": ds.meta["workers"],
    }
    print(f"raw mj_step (RK4, 15 DoF):          {out['raw_mj_step_us']:7.1f} us/step")
    print(f"simulate, unforced:                  {out['simulate_unforced_us_per_step']:7.1f} us/step"
          f"  ({out['simulate_unforced_over_raw']:.2f}x raw)")
    print(f"simulate, PD controller:             {out['simulate_pd_us_per_step']:7.1f} us/step"
          f"  ({out['simulate_pd_over_raw']:.2f}x raw; target < 5x)")
    print(f"training set, 30 x 5 s, generation:  {t_gen:7.2f} s on {ds.meta['workers']} workers (target < 20 s)")
    print(f"  + compressed save:                 {t_data:7.2f} s;  cached reload: {t_cached:.2f} s")
    (results_dir() / "bench_pendulum.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
