"""Benchmark of RO-LNN training (not a timed test). In one run, on one machine, for each thread count:

1. seconds per training epoch of the reference path (``ROLNN.loss(..., reference=True)``: autograd through the
   Taylor exponential and block Frechet derivatives) and of the default fast path (one autograd node per RK4
   stage with compiled kernels), for the pendulum at paper settings (4000 windows, H = 10, RK4) with batch 500
   and 128, and for the puppet (2000 windows of 351 coordinates with learned actuation, batch 500); the two
   paths are timed in alternation, the median of the rounds is kept, and their ratio is the speed-up;
2. the speed of the closed-form derivatives (d rho, d2rho[qd, qd], dM/dz) as a ratio to torch.func.

Writes ``results/bench_rolnn.json``. Run with ``make bench`` (``--threads 1 2``; ``--rounds`` per measurement).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from timing import best_of
from torch.func import jacfwd, jvp, vmap

from rolnn.core.geometry import vec_to_sym
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.core.training import TrainSettings, Windows, make_optimizer, make_windows
from rolnn.paths import results_dir
from rolnn.systems.pendulum.config import TRAIN_SET
from rolnn.systems.pendulum.data import generate_dataset


def epoch_times(windows: Windows, settings: TrainSettings, config: ModelConfig, batch: int, rounds: int,
                steps: int | None = None) -> dict:
    """Median seconds per epoch (``len(windows) / batch`` optimiser steps; with ``steps``, that many steps timed
    and scaled to an epoch) of the reference and the fast path, timed in alternation after one warm-up each."""
    paths = {}
    for ref in (True, False):
        model = ROLNN.from_config(config)
        paths[ref] = (model, make_optimizer(model, settings))
    n_steps = -(-len(windows) // batch)
    timed = n_steps if steps is None else min(steps, n_steps)

    def run(ref: bool) -> float:
        model, opt = paths[ref]
        t0 = time.perf_counter()
        for i in range(timed):
            sl = slice(i * batch, (i + 1) * batch)
            loss = model.loss(windows.q[sl], windows.qd[sl], windows.tau[sl], settings.dt, settings.weight_decay,
                              hold=settings.hold, reference=ref).total
            opt.zero_grad()
            loss.backward()
            opt.step()
        return (time.perf_counter() - t0) * n_steps / timed

    run(True)
    run(False)
    times: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(rounds):
        for ref in (True, False):
            times[ref].append(run(ref))
    ref_s, fast_s = statistics.median(times[True]), statistics.median(times[False])
    return {"batch_size": batch, "steps_per_epoch": n_steps, "steps_timed": timed, "rounds": rounds,
            "reference_seconds_per_epoch": ref_s, "seconds_per_epoch": fast_s, "speedup": ref_s / fast_s,
            "reference_rounds": times[True], "fast_rounds": times[False]}


def training(threads: int, rounds: int) -> dict:
    """Epoch times of both paths for the pendulum (batch 500 and 128) and the puppet at ``threads`` threads."""
    from rolnn.systems.puppet.data import generate_puppet_dataset
    from rolnn.systems.puppet.training import PUPPET_MODEL, PUPPET_SETTINGS, make_puppet_windows

    torch.set_num_threads(threads)
    s = TrainSettings()
    windows = make_windows(generate_dataset(TRAIN_SET, progress=False), s.n_windows, s.horizon, s.seed)
    out: dict = {"threads": threads}
    for batch, key in ((500, "pendulum"), (128, "pendulum_batch128")):
        r = epoch_times(windows, s, ModelConfig(), batch, rounds, steps=None if batch == 500 else 8)
        r["projected_2000_epochs_min"] = 2000 * r["seconds_per_epoch"] / 60
        r["reference_projected_2000_epochs_min"] = 2000 * r["reference_seconds_per_epoch"] / 60
        out[key] = r
    ps = PUPPET_SETTINGS
    pw = make_puppet_windows(generate_puppet_dataset(progress=False), ps.n_windows, ps.horizon, ps.dt, ps.seed)
    r = epoch_times(pw, ps, PUPPET_MODEL, ps.batch_size, rounds)
    r["puppet_projected_4800_epochs_h"] = 4800 * r["seconds_per_epoch"] / 3600
    r["reference_projected_4800_epochs_h"] = 4800 * r["reference_seconds_per_epoch"] / 3600
    out["puppet"] = r
    print(f"{threads} thread(s): pendulum batch 500 {out['pendulum']['reference_seconds_per_epoch']:.2f} -> "
          f"{out['pendulum']['seconds_per_epoch']:.2f} s/epoch ({out['pendulum']['speedup']:.2f}x, 2000 epochs "
          f"{out['pendulum']['projected_2000_epochs_min']:.0f} min); batch 128 "
          f"{out['pendulum_batch128']['speedup']:.2f}x; puppet {r['reference_seconds_per_epoch']:.2f} -> "
          f"{r['seconds_per_epoch']:.2f} s/epoch ({r['speedup']:.2f}x, 4800 epochs "
          f"{r['puppet_projected_4800_epochs_h']:.2f} h)")
    return out


def derivatives() -> dict:
    """Closed-form encoder jets and mass derivatives against torch.func (float64, batch 1000)."""
    m64 = ROLNN.from_config(ModelConfig(), dtype=torch.float64)
    b = 1000
    q = torch.randn(b, 15, dtype=torch.float64)
    qd = torch.randn(b, 15, dtype=torch.float64)
    z = torch.randn(b, 3, dtype=torch.float64)

    def enc1(x):
        return m64.encode(x[None])[0]

    def closed_enc():
        return m64.ae.encode_jet(q, qd)

    def func_enc():
        jac = vmap(jacfwd(enc1))(q)
        d2 = jvp(lambda y: jvp(m64.encode, (y,), (qd,))[1], (q,), (qd,))[1]
        return jac, d2

    def closed_mass():
        return m64.lnn.mass_derivatives(z)

    def mass_ref(x):  # the same M(z) through torch's matrix_exp (vmap cannot trace our data-dependent scaling)
        return torch.linalg.matrix_exp(vec_to_sym(m64.lnn.mass_net(x[None]), 3))[0]

    def func_mass():
        return vmap(jacfwd(mass_ref))(z)

    with torch.no_grad():
        _, jac_c, _, d2_c = closed_enc()
        jac_f, d2_f = func_enc()
        err_enc = max(float((jac_c - jac_f).abs().max()), float((d2_c - d2_f).abs().max()))
        err_mass = float((closed_mass()[1] - func_mass()).abs().max())
        t_ce, t_fe = best_of(closed_enc, 5, True), best_of(func_enc, 5, True)
        t_cm, t_fm = best_of(closed_mass, 5, True), best_of(func_mass, 5, True)

    return {
        "encoder_jet_closed_ms": 1e3 * t_ce, "encoder_jet_torch_func_ms": 1e3 * t_fe,
        "encoder_speedup": t_fe / t_ce, "encoder_max_abs_diff": err_enc,
        "mass_derivative_closed_ms": 1e3 * t_cm, "mass_derivative_torch_func_ms": 1e3 * t_fm,
        "mass_speedup": t_fm / t_cm, "mass_max_abs_diff": err_mass,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if any(t < 1 for t in args.threads) or args.rounds < 1:
        raise SystemExit("--threads and --rounds must be positive")
    runs = [training(t, args.rounds) for t in args.threads]
    best = min(runs, key=lambda r: r["pendulum"]["seconds_per_epoch"])
    torch.set_num_threads(1)
    out = {
        "machine": f"{torch.get_num_interop_threads()} inter-op threads; torch {torch.__version__}",
        "runs": runs,
        # headline: the thread count with the fastest pendulum epoch (each ratio measured at one thread count)
        "threads": best["threads"],
        "reference_seconds_per_epoch": best["pendulum"]["reference_seconds_per_epoch"],
        "seconds_per_epoch": best["pendulum"]["seconds_per_epoch"],
        "speedup": best["pendulum"]["speedup"],
        "projected_2000_epochs_min": best["pendulum"]["projected_2000_epochs_min"],
        "reference_projected_2000_epochs_min": best["pendulum"]["reference_projected_2000_epochs_min"],
        "puppet_seconds_per_epoch": best["puppet"]["seconds_per_epoch"],
        "puppet_reference_seconds_per_epoch": best["puppet"]["reference_seconds_per_epoch"],
        "puppet_speedup": best["puppet"]["speedup"],
        "puppet_projected_4800_epochs_h": best["puppet"]["puppet_projected_4800_epochs_h"],
        **derivatives(),
    }
    print(f"d rho + d2rho[qd, qd]: closed form {out['encoder_jet_closed_ms']:.2f} ms, torch.func "
          f"{out['encoder_jet_torch_func_ms']:.2f} ms ({out['encoder_speedup']:.1f}x); dM/dz: "
          f"{out['mass_speedup']:.1f}x")
    (results_dir() / "bench_rolnn.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
