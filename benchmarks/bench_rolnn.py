"""Benchmark of RO-LNN training (not a timed test). In one run, on one machine:

1. seconds per training epoch, for each thread count, of the three training paths: the reference
   (``ROLNN.loss(..., reference=True)``: autograd through the Taylor exponential and block Frechet derivatives), the
   stage-wise fast path (``fused=False``: one autograd node per RK4 stage with compiled per-state kernels) and the
   fused path (the default: the whole rollout one node, compiled forward and adjoint), for the pendulum at paper
   settings (4000 windows, H = 10, RK4) at batch 32, 128 and 500, and for the puppet (2000 windows of 351
   coordinates with learned actuation, batch 500: stage-wise, the fused path does not cover learned actuation);
   the paths are timed in alternation, the median of the rounds is kept, their ratios are the speed-ups;
2. the ensemble (one thread): K = 1, 2, 4, 8 models trained in one fused pass, at batch 32 and 128, and three seeds
   of batch 128 against one;
3. a profile of one optimiser step (one thread, batch 32, 128, 500, stage-wise and fused): the numba kernels, the
   torch operators, Python / dispatch / autograd, the optimiser, per step and per RK4 stage;
4. the speed of the closed-form derivatives (d rho, d2rho[qd, qd], dM/dz) as a ratio to torch.func.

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

from rolnn.core.fused import fused_losses
from rolnn.core.geometry import vec_to_sym
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.core.training import TrainSettings, Windows, make_optimizer, make_windows
from rolnn.paths import results_dir
from rolnn.systems.pendulum.config import TRAIN_SET
from rolnn.systems.pendulum.data import generate_dataset

PATHS = {"reference": {"reference": True}, "stagewise": {"fused": False}, "fused": {}}
"""The training paths, as keyword arguments of ROLNN.loss."""


def _stepper(windows: Windows, settings: TrainSettings, config: ModelConfig, batch: int, path: str,
             k: int = 1) -> callable:
    """A function that runs optimiser step i (batch ``batch``) of ``k`` fresh models (one fused pass for k > 1)."""
    models = [ROLNN.from_config(ModelConfig(**{**config.to_dict(), "seed": j})) for j in range(k)]
    opts = [make_optimizer(m, settings) for m in models]
    n_steps = -(-len(windows) // batch)

    def step(i: int) -> None:
        sl = slice((i % n_steps) * batch, (i % n_steps + 1) * batch)
        q, qd, tau = windows.q[sl], windows.qd[sl], windows.tau[sl]
        if k == 1:
            terms = [models[0].loss(q, qd, tau, settings.dt, settings.weight_decay, hold=settings.hold,
                                    **PATHS[path])]
        else:
            terms = fused_losses(models, q, qd, tau, settings.dt, settings.weight_decay, hold=settings.hold)
        for o in opts:
            o.zero_grad()
        torch.stack([t.total for t in terms]).sum().backward()
        for o in opts:
            o.step()

    return step


def epoch_times(windows: Windows, settings: TrainSettings, config: ModelConfig, batch: int, rounds: int,
                paths: tuple[str, ...], steps: dict[str, int] | None = None) -> dict:
    """Median seconds per epoch (``len(windows) / batch`` optimiser steps; ``steps[path]`` of them timed and scaled
    to an epoch) of each path, timed in alternation after one warm-up step each."""
    n_steps = -(-len(windows) // batch)
    timed = {p: min((steps or {}).get(p, n_steps), n_steps) for p in paths}
    steppers = {p: _stepper(windows, settings, config, batch, p) for p in paths}

    def run(p: str) -> float:
        t0 = time.perf_counter()
        for i in range(timed[p]):
            steppers[p](i)
        return (time.perf_counter() - t0) * n_steps / timed[p]

    for p in paths:
        steppers[p](0)
    times: dict[str, list[float]] = {p: [] for p in paths}
    for _ in range(rounds):
        for p in paths:
            times[p].append(run(p))
    out = {"batch_size": batch, "steps_per_epoch": n_steps, "steps_timed": timed, "rounds": rounds,
           "seconds_per_epoch": {p: statistics.median(v) for p, v in times.items()}, "rounds_seconds": times}
    sec = out["seconds_per_epoch"]
    if "stagewise" in sec:
        if "reference" in sec:
            out["stagewise_over_reference"] = sec["reference"] / sec["stagewise"]
        if "fused" in sec:
            out["fused_over_stagewise"] = sec["stagewise"] / sec["fused"]
    return out


def training(threads: int, rounds: int, windows: Windows, puppet: tuple) -> dict:
    """Epoch times of the three paths for the pendulum (batch 32, 128, 500) and of the reference and stage-wise
    paths for the puppet, at ``threads`` threads."""
    torch.set_num_threads(threads)
    s = TrainSettings()
    out: dict = {"threads": threads, "pendulum": {}}
    for batch, steps in ((32, {"reference": 6, "stagewise": 16, "fused": 32}),
                         (128, {"reference": 6, "stagewise": 12, "fused": 32}), (500, None)):
        r = epoch_times(windows, s, ModelConfig(), batch, rounds, tuple(PATHS), steps)
        r["projected_2000_epochs_min"] = {p: 2000 * v / 60 for p, v in r["seconds_per_epoch"].items()}
        out["pendulum"][str(batch)] = r
        sec = r["seconds_per_epoch"]
        print(f"{threads} thread(s), pendulum batch {batch}: reference {sec['reference']:.2f}, stage-wise "
              f"{sec['stagewise']:.2f}, fused {sec['fused']:.2f} s/epoch (fused {r['fused_over_stagewise']:.2f}x the "
              f"stage-wise path)")
    pw, ps, pcfg = puppet
    r = epoch_times(pw, ps, pcfg, ps.batch_size, rounds, ("reference", "stagewise"))
    r["projected_4800_epochs_h"] = {p: 4800 * v / 3600 for p, v in r["seconds_per_epoch"].items()}
    out["puppet"] = r
    print(f"{threads} thread(s), puppet: reference {r['seconds_per_epoch']['reference']:.2f}, stage-wise "
          f"{r['seconds_per_epoch']['stagewise']:.2f} s/epoch")
    return out


def ensemble(windows: Windows, rounds: int) -> dict:
    """Seconds per epoch of K = 1, 2, 4, 8 models in one fused pass (one thread), at batch 32 and 128; the
    throughput per model relative to K = 1; three seeds at batch 128 against one seed (fused) and against one seed
    on the stage-wise path."""
    torch.set_num_threads(1)
    s = TrainSettings()
    out: dict = {}
    for batch, steps in ((32, 24), (128, 8)):
        n_steps = -(-len(windows) // batch)
        row = {}
        for k in (1, 2, 3, 4, 8):
            step = _stepper(windows, s, ModelConfig(), batch, "fused", k)
            step(0)
            times = []
            for _ in range(rounds):
                t0 = time.perf_counter()
                for i in range(steps):
                    step(i)
                times.append((time.perf_counter() - t0) * n_steps / steps)
            row[str(k)] = statistics.median(times)
        one = row["1"]
        out[str(batch)] = {"seconds_per_epoch": row,
                           "throughput_per_model_vs_k1": {k: int(k) * one / v for k, v in row.items()}}
    stage = epoch_times(windows, s, ModelConfig(), 128, rounds, ("stagewise",), {"stagewise": 8})
    t3, t1 = out["128"]["seconds_per_epoch"]["3"], out["128"]["seconds_per_epoch"]["1"]
    out["three_seeds_batch128"] = {"seconds_per_epoch": t3, "over_one_fused": t3 / t1,
                                   "over_one_stagewise": t3 / stage["seconds_per_epoch"]["stagewise"]}
    print(f"ensemble, batch 128: 3 seeds {t3:.2f} s/epoch = {t3 / t1:.2f}x one seed (fused), "
          f"{out['three_seeds_batch128']['over_one_stagewise']:.2f}x one seed on the stage-wise path")
    return out


def _profile_one(path: str, batch: int, module: object, fns: tuple[str, ...], windows: Windows,
                 s: TrainSettings, n_steps: int) -> dict:
    """One row of :func:`profile`."""
    model = ROLNN.from_config(ModelConfig())
    opt = make_optimizer(model, s)
    spent = {"numba": 0.0}
    originals = {f: getattr(module, f) for f in fns}

    def timed(fn):  # noqa: ANN001, ANN202
        def wrapper(*a):  # noqa: ANN002, ANN202
            t0 = time.perf_counter()
            fn(*a)
            spent["numba"] += time.perf_counter() - t0
        return wrapper

    def loss_backward(i: int) -> None:
        sl = slice(i * batch, (i + 1) * batch)
        model.loss(windows.q[sl], windows.qd[sl], windows.tau[sl], s.dt, s.weight_decay,
                   **PATHS[path]).total.backward()

    try:
        for f, fn in originals.items():
            setattr(module, f, timed(fn))
        loss_backward(0)
        opt.step()
        opt.zero_grad()
        spent["numba"] = 0.0
        t_total = t_opt = 0.0
        for i in range(n_steps):
            t0 = time.perf_counter()
            loss_backward(i)
            t1 = time.perf_counter()
            opt.step()
            opt.zero_grad()
            t_total += time.perf_counter() - t0
            t_opt += time.perf_counter() - t1
        numba_s = spent["numba"]
        spent["numba"] = 0.0
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            t0 = time.perf_counter()
            for i in range(n_steps):
                loss_backward(i)
                opt.zero_grad()
            prof_wall = time.perf_counter() - t0
        aten = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key.startswith("aten::")) * 1e-6
        share = min(1.0, aten / max(prof_wall - spent["numba"], 1e-12))
    finally:
        for f, fn in originals.items():
            setattr(module, f, fn)
    ms = 1e3 / n_steps
    rest = t_total - t_opt - numba_s
    return {"path": path, "batch_size": batch, "step_ms": t_total * ms, "optimizer_ms": t_opt * ms,
            "numba_ms": numba_s * ms, "torch_ops_ms": share * rest * ms,
            "python_dispatch_ms": (1 - share) * rest * ms, "per_stage_ms": (t_total - t_opt) * ms / (4 * s.horizon),
            "numba_per_stage_ms": numba_s * ms / (4 * s.horizon)}


def profile(windows: Windows, n_steps: int = 6) -> dict:
    """Where one optimiser step's time goes (one thread), for the stage-wise and the fused path at batch 32, 128,
    500 [ms per step]: ``numba`` (the compiled kernels, timed by wrappers), ``optimizer`` (Riemannian Adam with the
    biorthogonal projection), ``torch_ops`` and ``python_dispatch`` (the rest of loss + backward, split by the share
    of aten operators' self time under torch.profiler), and per RK4 stage (loss + backward over the 4 H stages)."""
    from rolnn.core import kernels, rollout_kernels

    torch.set_num_threads(1)
    s = TrainSettings()
    names = {"stagewise": (kernels, ("latent_acceleration_forward", "latent_acceleration_backward")),
             "fused": (rollout_kernels, ("rollout_forward", "rollout_backward"))}
    out: dict = {}
    for path, (module, fns) in names.items():
        for batch in (32, 128, 500):
            r = out[f"{path}_{batch}"] = _profile_one(path, batch, module, fns, windows, s, n_steps)
            print(f"profile {path} batch {batch}: {r['step_ms']:.1f} ms/step = numba {r['numba_ms']:.1f} + torch ops "
                  f"{r['torch_ops_ms']:.1f} + Python/dispatch {r['python_dispatch_ms']:.1f} + optimiser "
                  f"{r['optimizer_ms']:.1f}")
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
    from rolnn.systems.puppet.data import generate_puppet_dataset
    from rolnn.systems.puppet.training import PUPPET_MODEL, PUPPET_SETTINGS, make_puppet_windows

    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if any(t < 1 for t in args.threads) or args.rounds < 1:
        raise SystemExit("--threads and --rounds must be positive")
    s = TrainSettings()
    windows = make_windows(generate_dataset(TRAIN_SET, progress=False), s.n_windows, s.horizon, s.seed)
    ps = PUPPET_SETTINGS
    pw = make_puppet_windows(generate_puppet_dataset(progress=False), ps.n_windows, ps.horizon, ps.dt, ps.seed)
    runs = [training(t, args.rounds, windows, (pw, ps, PUPPET_MODEL)) for t in args.threads]
    one = next((r for r in runs if r["threads"] == 1), runs[0])
    out = {
        "machine": f"{torch.get_num_interop_threads()} inter-op threads; torch {torch.__version__}",
        "runs": runs,
        "one_thread": {b: {"seconds_per_epoch": r["seconds_per_epoch"],
                           "fused_over_stagewise": r["fused_over_stagewise"]}
                       for b, r in one["pendulum"].items()},
        "fused_2000_epochs_batch500_one_thread_min": one["pendulum"]["500"]["projected_2000_epochs_min"]["fused"],
        "ensemble": ensemble(windows, args.rounds),
        "profile": profile(windows),
        **derivatives(),
    }
    torch.set_num_threads(1)
    print(f"d rho + d2rho[qd, qd]: closed form {out['encoder_jet_closed_ms']:.2f} ms, torch.func "
          f"{out['encoder_jet_torch_func_ms']:.2f} ms ({out['encoder_speedup']:.1f}x); dM/dz: "
          f"{out['mass_speedup']:.1f}x")
    (results_dir() / "bench_rolnn.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
