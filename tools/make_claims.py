"""Write book/claims.md (the status of every claim of the paper) and book/performance.md from results/*.json
(never hand-typed).

A paper-scale build (``make book``) reads the committed results/*.json, a quick build (``make book QUICK=1``,
``--quick``) the results/quick/*.json of its own chapters: a chapter and the claims page never disagree.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from statistics import median

ROOT = Path(__file__).resolve().parents[1]


QUICK = "--quick" in sys.argv[1:]
"""A quick build's claims page reads the quick results its chapters show; a paper-scale build the committed ones."""


def load(name: str) -> tuple[dict | None, str]:
    """A chapter's results and where they come from (scale and, for the pendulum, the variant of DESIGN section 3:
    the committed paper-scale pendulum results before December 2026 are of the `coupled` variant)."""
    sources = ((ROOT / "results" / "quick", "quick build"),) if QUICK else ((ROOT / "results", "paper scale"),)
    for folder, label in sources:
        path = folder / f"{name}.json"
        if path.is_file():
            data = json.loads(path.read_text())
            if "variant" in data:
                label += f", {data['variant']} variant"
            return data, label
    return None, "missing"


def main() -> int:
    rows = []
    pend, src = load("augmented_pendulum")
    if pend:
        ok = pend["mesh_peak_m"]["median"] < 0.05
        flat = pend.get("variant") == "paper"  # block-diagonal h: the 3-D submanifold is flat, PCA reaches the floor
        rows.append(
            (
                "the system is approximately reducible to 3 DoFs (the mesh moves little)",
                "reproduced on our definition" if ok else "not reproduced",
                f"median peak mesh {1e3 * pend['mesh_peak_m']['median']:.1f} mm vs pendulum "
                f"{pend['pend_peak_rad']['median']:.2f} rad; 3-D PCA RMSE {pend['pca_rmse']['3']:.4f} = "
                f"{pend['pca3_over_floor']:.2f}x the nonlinear floor "
                + ("(flat submanifold: a linear reduction suffices)" if flat else "(the coupling bends it)"),
                src,
                "executed/01_augmented_pendulum",
            )
        )
    tr, src = load("training")
    if tr:
        res = tr["residual_angle_deg"]
        first, last = res[min(res, key=int)], res[max(res, key=int)]
        done = tr["epochs_reached"] >= tr["epochs_planned"]
        if last["median_deg"] < 5.0:  # the paper: alpha -> pi/2
            status = "reproduced"
        elif last["median_deg"] < 0.5 * first["median_deg"]:
            status = "not reproduced: the residual shrinks but stays far from 0"
        else:
            status = "not reproduced"
        if not done:
            status += f" (training at epoch {tr['epochs_reached']} of {tr['epochs_planned']})"
        rows.append(
            (
                "alpha -> pi/2 after training (median residual angle 90 deg - alpha below 5 deg)",
                status,
                f"median residual {first['median_deg']:.1f} deg at epoch {min(res, key=int)} -> "
                f"{last['median_deg']:.1f} deg at epoch {max(res, key=int)}",
                src,
                "executed/02_learning",
            )
        )
    orth, src = load("orthogonality_claims")
    if orth:
        for c in orth["claims"]:
            rows.append((c["claim"], "holds" if c["reproduced"] else "does not hold",
                         c["numbers"], src, "executed/02b_orthogonality"))
    control = {name: load(name) for name in ("regulation", "tracking")}
    for name, page in (("regulation", "executed/03_regulation"), ("tracking", "executed/04_tracking")):
        r, src = control[name]
        if r:
            note = "" if r.get("model_epoch", 0) >= 2000 else f" (model at epoch {r.get('model_epoch')})"
            for c in r["claims"]:
                rows.append(
                    (
                        c["claim"],
                        ("reproduced" if c["reproduced"] else "not reproduced") + note,
                        c["numbers"],
                        src,
                        page,
                    )
                )
    reg, src = control["regulation"]
    if reg and "holding_force_relative_error" in reg:
        h = reg["holding_force_relative_error"]
        rows.append((
            "diagnosis (ours): the lifted RO-LNN holding force d rho^T g at the regulation set points",
            "measured",
            f"median error {100 * h['median']:.0f} % of ‖g‖ (learned), {100 * h['nominal_median']:.0f} % with the true "
            f"system pulled back through the learned embedding, {100 * h.get('floor_median', float('nan')):.0f} % "
            f"floor of any lift d rho^T tau ({100 * h.get('ideal_chart_floor_median', float('nan')):.0f} % for the "
            "ideal chart)",
            src, "executed/03_regulation"))
    trk, src = control["tracking"]
    if trk and "coverage" in trk:
        cov = trk["coverage"]
        rows.append((
            "diagnosis (ours): the tracking references against the training data",
            "measured",
            (f"{trk['reference_sampling']['rejected']} of {trk['reference_sampling']['rejected'] + len(cov)} circles "
             f"drawn were drawn again ({trk['reference_sampling'].get('rejected_joint_range', '?')} outside the "
             f"training data's joint range, {trk['reference_sampling'].get('rejected_latent_box', '?')} outside the "
             "latent box); "
             f"{100 * trk['reference_sampling']['inside_latent_box']:.0f} % of the reference states inside the "
             "training latent box (goal 95 %); " if "reference_sampling" in trk else "")
            + f"{sum(c['fraction_outside'] > 0.5 for c in cov)} of {len(cov)} circles lie mostly outside the training "
            f"latent box; lifted feedforward error, median over circles: "
            f"{100 * median(c['feedforward_error']['median_relative'] for c in cov):.0f} % (learned), "
            f"{100 * median(c['feedforward_error']['nominal_median_relative'] for c in cov):.0f} % (nominal), "
            f"{100 * median(c['feedforward_error'].get('floor_median_relative', float('nan')) for c in cov):.0f} % "
            "(floor of any lift)",
            src, "executed/04_tracking"))
    ids, src = load("identities")
    if ids:
        worst = max(v for k, v in ids["max_residuals"].items() if "finite differences" not in k)
        rows.append(
            (
                "the AE is a projection and Delta_perp = 0 for an M-orthogonal reduction "
                "(App. latent_convergence_bounds)",
                "reproduced" if worst < 1e-10 else "not reproduced",
                f"largest residual {worst:.1e} over {ids['n_samples']} states",
                src,
                "executed/00b_identities",
            )
        )
    geo, src = load("pullback_geometry")
    if geo:
        n = sum("exactly_zero" in v for v in geo["checks"].values())
        rows.append(
            (
                "the pullback identities (eqs. pullback_coriolis, app_simplification_d2_rho, "
                "lyapunov_derivative_simple)",
                "reproduced (exact)" if geo["all_identities_exact"] else "not reproduced",
                f"{n} identities simplify to 0 in SymPy",
                src,
                "executed/00_pullback_geometry",
            )
        )
    pup, src = load("puppet")
    if pup:
        note = "" if pup["model_epoch"] >= pup["epochs_planned"] else (
            f" (model at epoch {pup['model_epoch']} of {pup['epochs_planned']})")
        for c in pup["claims"]:
            rows.append((c["claim"], ("reproduced" if c["reproduced"] else "not reproduced") + note, c["numbers"],
                         src, "executed/06_puppet"))
        chk = pup.get("model_checks")
        if chk:
            a, p = chk["actuation"], chk["prediction"]
            rows.append((
                "diagnosis (ours): the learned actuation against the simulated wrist",
                "measured" + note,
                f"step responses ({a['seconds']:g} s, {a['n_scored']} commands from {len(a['start_labels'])} rest "
                f"states): median cosine (predicted, true effect on the keypoints) {a['median_cos']:.2f}, "
                f"{100 * a['fraction_cos_above_0.5']:.0f} % above 0.5; open-loop prediction of the reference pulses "
                f"after {p['horizons_s'][-1]:g} s: error {', '.join(f'{e[-1]:.0f}' for e in p['error_mm'])} mm vs "
                f"motion {', '.join(f'{m[-1]:.0f}' for m in p['motion_mm'])} mm"
                + ("; median learned latent forces over the data: " + ", ".join(
                    f"{k} {v:.1e}" for k, v in pup["latent_term_scales"].items())
                   if "latent_term_scales" in pup else ""),
                src, "executed/06_puppet"))
    iss, src = load("iss")
    if iss:
        rows.append(
            (
                "Thm. latentISS: the latent error stays in the ISS tube (measured, beyond the paper)",
                f"held on {iss['n_held']} of {iss['n_computable']} runs with computable constants",
                f"{iss['n_diverged']} of {iss['n_runs']} runs diverged; median max ‖x‖ / bound "
                f"{iss['median_tightness']:.1e}"
                if iss["median_tightness"] is not None
                else "no computable run",
                src,
                "executed/05_iss",
            )
        )
    lines = [
        "# Claim status",
        "",
        "Generated by `tools/make_claims.py` at every book build from the same results as the chapters of this build "
        + ("(`results/quick/*.json`: a quick build, not the paper-scale results)." if QUICK
           else "(`results/*.json`, paper scale)."),
        "Decisions behind the numbers: [reproducibility notes](reproducibility.md).",
        "",
        "| claim | status | numbers | from |",
        "|---|---|---|---|",
    ]
    def cell(x: str) -> str:  # a "|" inside a cell would split the table
        return str(x).replace("|", "\\|")

    lines += [f"| {cell(c)} | {cell(s)} | {cell(n)} | [{p.split('/')[-1]}]({p}) ({src}) |" for c, s, n, src, p in rows]
    (ROOT / "book" / "claims.md").write_text("\n".join(lines) + "\n")
    (ROOT / "book" / "performance.md").write_text(performance())
    print(f"book/claims.md: {len(rows)} claims; book/performance.md from results/bench_*.json")
    return 0


def performance() -> str:
    """book/performance.md from results/bench_*.json (written by `make bench`)."""

    def get(name: str) -> dict | None:
        path = ROOT / "results" / f"{name}.json"
        return json.loads(path.read_text()) if path.is_file() else None

    out = [
        "# Performance",
        "",
        "Generated from `results/bench_*.json`, written by `make bench` (`benchmarks/`); ratios are measured within",
        "one run on one machine. Rerun `make bench` to refresh them.",
        "",
    ]
    p = get("bench_pendulum")
    if p:
        out += [
            "## Simulation and data",
            "",
            f"Machine: {p['machine']}.",
            "",
            "| what | measured | target |",
            "|---|---|---|",
            f"| raw `mj_step` of the 15-DoF model (RK4) | {p['raw_mj_step_us']:.1f} us/step | |",
            f"| `AugmentedPendulum.simulate`, unforced | {p['simulate_unforced_us_per_step']:.1f} us/step "
            f"({p['simulate_unforced_over_raw']:.1f}x raw) | |",
            f"| `simulate` with a PD controller | {p['simulate_pd_us_per_step']:.1f} us/step "
            f"({p['simulate_pd_over_raw']:.1f}x raw) | < 5x |",
            f"| full training set, 30 runs x 5 s, PD+ with the exact model | {p['train_set_generation_s']:.1f} s on "
            f"{p['train_set_workers']} worker processes | < 20 s |",
            f"| the same, plus the compressed save | {p['train_set_generation_and_save_s']:.1f} s | |",
            f"| reloading it from the cache | {p['train_set_cached_load_s']:.2f} s | |",
            "",
        ]
    r = get("bench_rolnn")
    if r and "runs" in r:
        out += [
            "## Training",
            "",
            "Seconds per training epoch of the reference path (`ROLNN.loss(..., reference=True)`: autograd through the",
            "Taylor exponential, its block Frechet derivatives and `linalg.solve`) and of the default fast path (one",
            "autograd node per RK4 stage: the networks and their backward written out, M and D by one Jacobi",
            "eigendecomposition each and Daleckii-Krein derivatives in compiled kernels), timed in alternation in one",
            "run (median of the rounds). Both compute the same loss and gradients: they agree to 1e-8 relative in",
            "float64 (tests/test_fastpath.py). Paper settings: pendulum 4000 windows, H = 10, RK4; puppet 2000",
            "windows of 351 coordinates with learned actuation, latent force held per step.",
            "",
            "| threads | system, batch | reference s/epoch | fast s/epoch | speed-up | projected, reference -> fast |",
            "|---|---|---|---|---|---|",
        ]
        for run in r["runs"]:
            t = run["threads"]
            for key, label in (("pendulum", "pendulum, 500"), ("pendulum_batch128", "pendulum, 128")):
                x = run[key]
                out.append(f"| {t} | {label} | {x['reference_seconds_per_epoch']:.2f} | {x['seconds_per_epoch']:.2f} | "
                           f"{x['speedup']:.2f}x | 2000 epochs: {x['reference_projected_2000_epochs_min']:.0f} -> "
                           f"{x['projected_2000_epochs_min']:.0f} min |")
            x = run["puppet"]
            out.append(f"| {t} | puppet, 500 | {x['reference_seconds_per_epoch']:.2f} | {x['seconds_per_epoch']:.2f} | "
                       f"{x['speedup']:.2f}x | 4800 epochs: {x['reference_projected_4800_epochs_h']:.1f} -> "
                       f"{x['puppet_projected_4800_epochs_h']:.1f} h |")
        out += [
            "",
            f"Targets: pendulum 2000 epochs < 30 min (best here: {r['projected_2000_epochs_min']:.0f} min, "
            f"{r['speedup']:.1f}x, {r['threads']} thread(s)); puppet 4800 epochs < 2 h "
            f"({r['puppet_projected_4800_epochs_h']:.1f} h). Batch 128 runs 8 of its 32 steps per epoch, scaled.",
            "",
            "## Derivatives",
            "",
            "| what | measured |",
            "|---|---|",
            f"| d rho and d2rho[qd, qd], batch 1000: closed form vs `torch.func` | {r['encoder_jet_closed_ms']:.1f} ms "
            f"vs {r['encoder_jet_torch_func_ms']:.1f} ms ({r['encoder_speedup']:.0f}x; agree to "
            f"{r['encoder_max_abs_diff']:.0e}) |",
            f"| dM/dz, batch 1000: closed form vs `torch.func` jacfwd of `matrix_exp` | "
            f"{r['mass_derivative_closed_ms']:.1f} ms vs {r['mass_derivative_torch_func_ms']:.1f} ms "
            f"({r['mass_speedup']:.1f}x) |",
            "",
        ]
    c = get("bench_control")
    if c:
        out += [
            "## Controllers",
            "",
            "Latency of one control step for one state (p50 / p99 over 3000 calls, one thread).",
            "",
            "| controller | p50 | p99 | p50 / one `mj_step` |",
            "|---|---|---|---|",
            f"| one `mj_step` (RK4, 15 DoF) | {c['mj_step_us']['p50']:.1f} us | {c['mj_step_us']['p99']:.1f} us | 1 |",
        ]
        out += [
            f"| {name} | {v['p50_us']:.1f} us | {v['p99_us']:.1f} us | {v['p50_over_mj_step']:.1f} |"
            for name, v in c["controllers"].items()
        ]
        out += [
            "",
            "The target for the RO-LNN fast path is p50 < 100 us (a 1 kHz loop with margin); it equals the torch "
            "reference to 1e-10 (tested).",
            "",
        ]
    notes = ROOT / "book" / "performance_notes.md"
    if notes.is_file():
        out += [notes.read_text()]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
