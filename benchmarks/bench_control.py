"""Benchmark of the controllers (not a timed test): p50 / p99 latency of one control step of PD, PDPlus,
LatentPDPlus (torch reference and closed-form fast path) and HybridLatentPD, next to one mj_step of the
same model, as ratios; the puppet's UnderactuatedLatentPDPlus (n = 351, target p50 < 1 ms) next to one puppet
mj_step and one observation (117 keypoints and their velocities); with ``--experiments`` also the wall time
of the full regulation and tracking experiments. Writes ``results/bench_control.json``.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np
import torch

from rolnn.control import PD, HybridLatentPD, LatentPDPlus, PDPlus, TabulatedReference
from rolnn.core.model import load_pretrained
from rolnn.core.training import DT
from rolnn.paths import results_dir
from rolnn.systems.pendulum.config import TRACK_LATENT_KD, TRACK_LATENT_KP, TRACK_PD_KD, TRACK_PD_KP
from rolnn.systems.pendulum.controllers import LinearIntrusive
from rolnn.systems.pendulum.mechanics import AugmentedPendulum
from rolnn.systems.puppet.config import PUPPET_PAPER_KD, PUPPET_PAPER_KP


def latency(fn, n: int = 3000) -> tuple[float, float]:
    for _ in range(50):
        fn()
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return float(np.percentile(ts, 50) * 1e6), float(np.percentile(ts, 99) * 1e6)


def puppet_latency() -> dict:
    from rolnn.control import ConstantReference, UnderactuatedLatentPDPlus
    from rolnn.systems.puppet.experiments import Pulse
    from rolnn.systems.puppet.scene import Puppet

    puppet = Puppet()
    model = load_pretrained("puppet", "best-available")
    tr = puppet.simulate(Pulse(np.array([0.6, 0.0, 0.8]), 0.6, 1.5), 2.0, record_every=100, record_qpos=True)
    ctrl = UnderactuatedLatentPDPlus(model, np.diag(PUPPET_PAPER_KP), np.diag(PUPPET_PAPER_KD),
                                     ConstantReference(tr.q[-1]))
    m = puppet.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = tr.meta["qpos"][-1], tr.meta["qvel"][-1]
    mujoco.mj_forward(m, d)
    q, qd = puppet.observe(d)
    step = latency(lambda: mujoco.mj_step(m, d), 1000)
    obs = latency(lambda: puppet.observe(d), 1000)
    ctl = latency(lambda: ctrl(0.0, q, qd), 1000)
    out = {"mj_step_us": {"p50": step[0], "p99": step[1]}, "observe_us": {"p50": obs[0], "p99": obs[1]},
           "UnderactuatedLatentPDPlus_us": {"p50": ctl[0], "p99": ctl[1]}, "controller_over_mj_step": ctl[0] / step[0]}
    print(f"{'puppet mj_step (nv 33)':34s} p50 {step[0]:8.1f} us  p99 {step[1]:8.1f} us")
    print(f"{'puppet observe (117 keypoints)':34s} p50 {obs[0]:8.1f} us  p99 {obs[1]:8.1f} us")
    print(f"{'UnderactuatedLatentPDPlus (n 351)':34s} p50 {ctl[0]:8.1f} us  p99 {ctl[1]:8.1f} us  "
          f"({ctl[0] / step[0]:5.1f}x mj_step)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--experiments", action="store_true", help="also time the full experiments")
    args = ap.parse_args()
    torch.set_num_threads(1)
    system = AugmentedPendulum()
    model = load_pretrained("pendulum", "best-available")
    rng = np.random.default_rng(0)
    n = 100
    q_ref = system.h(np.r_[rng.uniform(-1, 1, 3), rng.uniform(-0.01, 0.01, 12)])
    ref = TabulatedReference(DT, np.tile(q_ref, (n, 1)), np.zeros((n, 15)), np.zeros((n, 15)))
    q = system.h(np.r_[0.3, -0.2, 0.1, np.full(12, 0.004)])
    qd = rng.standard_normal(15) * 0.1
    g = TRACK_PD_KP, TRACK_PD_KD
    ctrls = {
        "PD": PD(*g, ref),
        "PDPlus (exact model)": PDPlus(system, *g, ref),
        "LinearIntrusive": LinearIntrusive(system, g[0][:3], g[1][:3], ref),
        "LatentPDPlus (torch reference)": LatentPDPlus(model, TRACK_LATENT_KP, TRACK_LATENT_KD, ref,
                                                       backend="torch"),
        "LatentPDPlus (fast path)": LatentPDPlus(model, TRACK_LATENT_KP, TRACK_LATENT_KD, ref),
        "HybridLatentPD (fast path)": HybridLatentPD(model, *g, ref),
    }
    d = mujoco.MjData(system.mj_model)
    d.qpos[:] = system.h_inv(q)
    p50_step, p99_step = latency(lambda: mujoco.mj_step(system.mj_model, d))
    out = {"mj_step_us": {"p50": p50_step, "p99": p99_step}, "controllers": {}}
    print(f"{'one mj_step (RK4, 15 DoF)':34s} p50 {p50_step:8.1f} us  p99 {p99_step:8.1f} us")
    for name, c in ctrls.items():
        n_rep = 300 if "torch" in name else 3000
        p50, p99 = latency(lambda c=c: c(0.01, q, qd), n_rep)
        out["controllers"][name] = {"p50_us": p50, "p99_us": p99, "p50_over_mj_step": p50 / p50_step}
        print(f"{name:34s} p50 {p50:8.1f} us  p99 {p99:8.1f} us  ({p50 / p50_step:5.1f}x mj_step)")
    out["puppet"] = puppet_latency()
    if args.experiments:
        from rolnn.systems.pendulum.experiments import run_regulation, run_tracking
        from rolnn.systems.pendulum.setup import PendulumSetup

        setup = PendulumSetup.load("paper")
        t0 = time.perf_counter()
        run_regulation(setup, progress=False)
        out["regulation_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_tracking(setup, progress=False)
        out["tracking_seconds"] = time.perf_counter() - t0
        print(f"full regulation experiment {out['regulation_seconds']:.1f} s, tracking {out['tracking_seconds']:.1f} s")
    (results_dir() / "bench_control.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
