"""Benchmark of the RO-LNN (not a timed test): prints, in one run,

1. seconds per training epoch at paper settings (4000 windows, H = 10, RK4) and the projected time of
   2000 epochs (target < 30 min on 2 CPU cores);
2. the speed of the closed-form derivatives (d rho, d2rho[qd, qd], dM/dz) as a ratio to torch.func
   (vmap of jacfwd / nested jvp) computing the same quantities, checked to agree.

Writes ``results/bench_rolnn.json``. Run with ``make bench`` (threads: ``--threads``).
"""

from __future__ import annotations

import argparse
import json

import torch
from timing import best_of
from torch.func import jacfwd, jvp, vmap

from rolnn.config import TRAIN_SET
from rolnn.data import generate_dataset
from rolnn.geometry import vec_to_sym
from rolnn.model import ROLNN, ModelConfig
from rolnn.paths import results_dir
from rolnn.training import TrainSettings, make_optimizer, make_windows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    s = TrainSettings()
    windows = make_windows(generate_dataset(TRAIN_SET, progress=False), s.n_windows, s.horizon, s.seed)
    model = ROLNN.from_config(ModelConfig())
    opt = make_optimizer(model, s)

    def epoch() -> None:
        for i in range(0, len(windows), s.batch_size):
            sl = slice(i, i + s.batch_size)
            loss = model.loss(windows.q[sl], windows.qd[sl], windows.tau[sl], s.dt, s.weight_decay).total
            opt.zero_grad()
            loss.backward()
            opt.step()

    t_epoch = best_of(epoch, repeats=2, warmup=True)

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

    out = {
        "threads": args.threads,
        "seconds_per_epoch": t_epoch,
        "projected_2000_epochs_min": 2000 * t_epoch / 60,
        "encoder_jet_closed_ms": 1e3 * t_ce, "encoder_jet_torch_func_ms": 1e3 * t_fe,
        "encoder_speedup": t_fe / t_ce, "encoder_max_abs_diff": err_enc,
        "mass_derivative_closed_ms": 1e3 * t_cm, "mass_derivative_torch_func_ms": 1e3 * t_fm,
        "mass_speedup": t_fm / t_cm, "mass_max_abs_diff": err_mass,
    }
    print(f"training epoch (4000 windows, H = 10, batch {s.batch_size}, {args.threads} threads): {t_epoch:.2f} s"
          f" -> 2000 epochs ~ {out['projected_2000_epochs_min']:.0f} min (target < 30 min)")
    print(f"d rho + d2rho[qd, qd], batch {b}: closed form {1e3 * t_ce:.2f} ms, torch.func {1e3 * t_fe:.2f} ms"
          f" ({out['encoder_speedup']:.1f}x; max diff {err_enc:.1e})")
    print(f"dM/dz, batch {b}: closed form {1e3 * t_cm:.2f} ms, torch.func {1e3 * t_fm:.2f} ms"
          f" ({out['mass_speedup']:.1f}x; max diff {err_mass:.1e})")
    out["puppet"] = puppet_batches(s.batch_size)
    (results_dir() / "bench_rolnn.json").write_text(json.dumps(out, indent=2))


def puppet_batches(batch_size: int) -> dict:
    """One training step of the puppet RO-LNN (351-128-64-32-6 with B_theta) on a batch of windows, with the
    input force held per RK4 stage ("force") or per step ("latent", our puppet setting), as a ratio."""
    from rolnn.data import generate_puppet_dataset
    from rolnn.training import PUPPET_MODEL, PUPPET_SETTINGS, make_puppet_windows

    ps = PUPPET_SETTINGS
    w = make_puppet_windows(generate_puppet_dataset(progress=False), batch_size, ps.horizon, ps.dt, ps.seed)
    model = ROLNN.from_config(PUPPET_MODEL)
    opt = make_optimizer(model, ps)
    times = {}
    for hold in ("force", "latent"):
        def step(hold: str = hold) -> None:
            loss = model.loss(w.q, w.qd, w.tau, ps.dt, ps.weight_decay, hold=hold).total
            opt.zero_grad()
            loss.backward()
            opt.step()

        times[hold] = best_of(step, repeats=3, warmup=True)
    batches = -(-ps.n_windows // batch_size)
    out = {"batch_seconds": times, "latent_hold_speedup": times["force"] / times["latent"],
           "projected_seconds_per_epoch": batches * times["latent"],
           "projected_4800_epochs_h": 4800 * batches * times["latent"] / 3600}
    print(f"puppet training step, batch {batch_size}: force held per stage {times['force']:.3f} s, per step "
          f"{times['latent']:.3f} s ({out['latent_hold_speedup']:.2f}x) -> ~{out['projected_seconds_per_epoch']:.1f} s "
          f"per epoch, 4800 epochs ~ {out['projected_4800_epochs_h']:.1f} h")
    return out


if __name__ == "__main__":
    main()
