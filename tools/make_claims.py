"""Write book/claims.md (the status of every claim of the paper) and book/performance.md from results/*.json
(never hand-typed). The claims page only formats the :class:`rolnn.evaluation.Claim` records the chapters wrote
(``claims`` and ``diagnoses`` of each results file): the thresholds that decide them live in the library.

A paper-scale build (``make book``) reads the committed results/*.json, a quick build (``make book QUICK=1``,
``--quick``) the results/quick/*.json of its own chapters: a chapter and the claims page never disagree.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from rolnn.chapters import all_chapters
from rolnn.evaluation import Claim

ROOT = Path(__file__).resolve().parents[1]


QUICK = "--quick" in sys.argv[1:]
"""A quick build's claims page reads the quick results its chapters show; a paper-scale build the committed ones."""


def load(name: str) -> tuple[dict | None, str]:
    """A chapter's results and where they come from: the folder its chapters wrote them to
    (``rolnn.paths.results_dir``: ``$ROLNN_RESULTS`` or results/, its quick/ subfolder for a quick build), the scale
    and, for the pendulum, the variant. A file of the other scale is an error: the page never quotes a quick number
    as paper scale, or the reverse. So is a file computed from a model that has changed since
    (``rolnn.paths.check_provenance``: the sha256 of every checkpoint its chapter loaded), or one that does not say
    which models it came from (``provenance``; ``seed_claims.json``: each run's snapshot and its sha256)."""
    from rolnn.paths import check_provenance, read_json, results_dir

    path = results_dir(QUICK) / f"{name}.json"
    if not path.is_file():
        return None, "missing"
    data = read_json(path, "rerun its chapter")
    if "quick" in data and bool(data["quick"]) != QUICK:
        raise SystemExit(f"{path} holds {'quick' if data['quick'] else 'paper-scale'} results, but this is a "
                         f"{'quick' if QUICK else 'paper-scale'} build of the claims page; rerun its chapter at the "
                         "build's scale (make notebooks, or QUICK=1)")
    problems = seed_run_problems(data, path) if name == "seed_claims" else check_provenance(data, str(path))
    if problems:
        raise SystemExit("the claims page refuses to quote stale results:\n  " + "\n  ".join(problems))
    SOURCES[name] = (path, data)
    label = "quick build" if QUICK else "paper scale"
    if "variant" in data:
        label += f", {data['variant']} variant"
    return data, label


SOURCES: dict[str, tuple[Path, dict]] = {}
"""Every results file the page quotes, with its data (filled by :func:`load`)."""


def seed_run_problems(data: dict, path: Path) -> list[str]:
    """``seed_claims.json`` records per seed the run, its snapshot and epoch, and (since December 20, 2026) the
    snapshot's sha256: the runs whose committed snapshot is no longer the one the claims were computed from."""
    from rolnn.core.checkpoints import checkpoint_dir, sha256_file

    out = []
    for seed, r in data.get("runs", {}).items():
        snap = checkpoint_dir() / r["run"] / f"{r['model']}.pt"
        if not snap.is_file():
            out.append(f"{path}: seed {seed}'s model {snap} no longer exists: rerun python -m "
                       "rolnn.systems.pendulum.recipes claims")
            continue
        sha = r.get("model_sha256")
        meta = json.loads(snap.with_suffix(".json").read_text())
        if (sha is not None and sha256_file(snap) != sha) or (
                sha is None and int(meta.get("epoch", -1)) != int(r["epoch"])):
            out.append(f"{path}: seed {seed}'s model {snap} has changed since its claims were computed (epoch "
                       f"{r['epoch']}): rerun python -m rolnn.systems.pendulum.recipes claims")
    return out


def sources_section() -> list[str]:
    """Where every number of the page comes from: per results file its scale and the sha256 of the models it was
    computed from, each checked against the committed file at this build."""
    rows = []
    for name, (path, data) in SOURCES.items():
        prov = data.get("provenance", {})
        models = prov.get("models")
        if name == "seed_claims":
            models = {f"data/checkpoints/{r['run']}/{r['model']}.pt": r.get("model_sha256", f"epoch {r['epoch']}")
                      for r in data["runs"].values()}
        shown = "; ".join(f"`{m}` {sha[:12]}" for m, sha in (models or {}).items()) or "none (no trained model)"
        scale = prov.get("scale", "quick" if QUICK else "paper")
        rows.append(f"| `{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}` | {scale} | {cell(shown)} |")
    return ["", "## Where the numbers come from", "",
            "Each results file this page quotes, the scale it was computed at and the models it was computed from "
            "(sha256 of the weights file, first 12 digits). The build checks every one against the committed "
            "file and refuses to quote a file whose model has changed since, or that does not name its models.", "",
            "| results file | scale | models (sha256) |", "|---|---|---|", *rows]


CHAPTERS = tuple(name for ch in all_chapters().values() for name in ch.results)
"""The results whose Claim records the claims page lists, in book order (:mod:`rolnn.chapters`: each chapter
registers the files it writes)."""


def rolnn_results() -> Path:
    from rolnn.paths import results_dir

    return results_dir(QUICK)


def cell(x: object) -> str:
    """A table cell: a "|" inside it would split the table."""
    return str(x).replace("|", "\\|")


def link(source: str) -> str:
    return f"[{source.split('/')[-1]}]({source})"


def chapter_records(name: str, data: dict) -> list[dict]:
    """The claims and diagnoses of a chapter's results; an error where there are none (an empty or cut file) or
    one names no source chapter."""
    recs = data.get("claims", []) + data.get("diagnoses", [])
    if not recs:
        raise SystemExit(f"{rolnn_results() / (name + '.json')} holds no claims or diagnoses (empty or cut): "
                         "rerun its chapter, or restore the file from git")
    for c in recs:
        if not Claim.from_dict(c).source:
            raise ValueError(f"results {name}.json: the claim {c['claim']!r} names no source chapter; rerun it")
    return recs


def main() -> int:
    from rolnn.evaluation.claims import paper_claim_rows, status_badge

    results, labels, missing = {}, {}, []
    for name in CHAPTERS:
        data, src = load(name)
        if data is None:  # a chapter not run in this build: said on the page and here, never dropped silently
            missing.append(name)
            print(f"warning: {name}.json is missing from {rolnn_results()}: its chapter's claims are not on the "
                  "claims page; run the chapter (make notebooks)", file=sys.stderr)
            continue
        results[name], labels[name] = chapter_records(name, data), src
    paper, findings = paper_claim_rows(results)
    seeds, seeds_src = load("seed_claims")
    over_seeds = (seeds or {}).get("holds", {})
    scale = ("`results/quick/*.json`: a quick build, not the paper-scale results" if QUICK
             else "`results/*.json`, paper scale")

    def paper_row(r: dict) -> str:
        if r["claim"] is None:
            return f"| {cell(r['statement'])} | {status_badge(r)} | no chapter has measured it in this build |"
        seeds_note = (f"; holds on {over_seeds[r['claim']]} of {seeds['n_seeds']} training seeds"
                      if r["claim"] in over_seeds else "")
        return (f"| {cell(r['statement'])} | {status_badge(r)} | {cell(r['numbers'])} ({link(r['source'])})"
                f"{seeds_note} |")

    head = "| the paper says | status | our numbers (chapter) |\n|---|---|---|"
    n_ok = sum(r.get("reproduced") is True for r in paper)
    n_claims = len({r["statement"].split(" [")[0] for r in paper})
    verdict = [f"**{n_ok} of {len(paper)}** measurements of the paper's {n_claims} claims reproduce in this build "
               f"({scale}; the puppet's claims are measured on two set-ups); the [claims page](claims.md) has each "
               "with its caveats, and our own findings.", "", head,
               *[paper_row(r) for r in paper]]
    (ROOT / "book" / "verdict.md").write_text("\n".join(verdict) + "\n")
    lines = ["# Claim status", "",
             f"Generated by `tools/make_claims.py` at every book build from the same results as the chapters of this "
             f"build ({scale}). Decisions behind the numbers: [reproducibility notes](reproducibility.md).", "",
             *(["```{warning}", "Not in this build (their chapters were not run, so their claims are missing "
                "below): " + ", ".join(f"`{m}.json`" for m in missing) + ".", "```", ""] if missing else []),
             "## The paper's claims", "", "In the paper's order; a status carries its caveat (the model's epoch, "
             "diverged runs, the set-up).", "", head, *[paper_row(r) for r in paper], "",
             "## Our findings, by chapter", "",
             "What we measured beyond the paper's claims: diagnoses, ablations and stress tests (open a chapter).", ""]
    by_chapter: dict[str, list[tuple[str, dict]]] = {}
    for name, c in findings:
        by_chapter.setdefault(c["source"], []).append((name, c))
    for source in sorted(by_chapter):
        items = by_chapter[source]
        lines += [f":::{{dropdown}} {source.split('/')[-1]}: {len(items)} finding{'s' * (len(items) != 1)}",
                  f"From {link(source)} ({', '.join(sorted({labels[n] for n, _ in items}))}).", "",
                  "| finding | status | numbers |", "|---|---|---|",
                  *[f"| {cell(c['claim'])} | {status_badge(c)} | {cell(c['numbers'])} |" for _, c in items],
                  ":::", ""]
    if seeds is not None:
        lines += seed_section(seeds, seeds_src)
    lines += sources_section()
    (ROOT / "book" / "claims.md").write_text("\n".join(lines) + "\n")
    (ROOT / "book" / "performance.md").write_text(performance())
    print(f"book/claims.md: {len(paper)} paper claims, {len(findings)} findings; book/verdict.md; "
          "book/performance.md from results/bench_*.json")
    return 0


def seed_section(data: dict, src: str) -> list[str]:
    """The claims page's section of each control claim per training seed (``results/seed_claims.json``, written by
    ``python -m rolnn.systems.pendulum.recipes claims``): "holds on k of n" and each seed's numbers."""
    from rolnn.systems.pendulum.recipes_report import seed_claims_rows

    rows = seed_claims_rows(data)
    if not rows:
        return []
    seeds = list(data["runs"])
    epochs = ", ".join(f"seed {s}: `{r['run']}` {r['model']} (epoch {r['epoch']})" for s, r in data["runs"].items())
    out = ["", "## Each control claim per training seed", "",
           f"The control claims of chapters 03 and 04, recomputed as those chapters compute them (their test "
           f"problems, {data['n_trials']} per task) for the `{data.get('change', '?')}` set-up trained from "
           f"{len(seeds)} seeds ({src}): {epochs}.", "",
           "| claim | holds on | " + " | ".join(f"seed {s}" for s in seeds) + " |",
           "|---|---|" + "---|" * len(seeds)]
    out += [f"| {r['claim']} | {r['holds']} of {r['of']} | "
            + " | ".join(str(r["numbers"][s]).replace("|", "\\|") for s in seeds) + " |" for r in rows]
    return out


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
    if r and "one_thread" in r:
        out += _training_tables(r)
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


def _training_tables(r: dict) -> list[str]:
    """The training part of book/performance.md: the three paths per batch and thread count, the ensemble, the
    profile of one step, the derivatives."""
    out = [
        "## Training",
        "",
        "Seconds per training epoch of the three training paths, timed in alternation in one run (median of the",
        "rounds): the reference (`ROLNN.loss(..., reference=True)`: autograd through the Taylor exponential, its",
        "block Frechet derivatives and `linalg.solve`), the stage-wise fast path (`fused=False`: one autograd node",
        "per RK4 stage, the networks and their backward written out, M and D by one Jacobi eigendecomposition each",
        "and Daleckii-Krein derivatives in compiled kernels) and the fused path, the default (`rolnn.core.fused`:",
        "the whole RK4 rollout of the latent model, decoder pullback included, one autograd node whose forward and",
        "adjoint are compiled kernels, `rolnn.core.rollout_kernels`). All three compute the same loss and gradients:",
        "they agree to 1e-8 relative in float64 (`tests/test_fastpath.py`). Paper settings: pendulum 4000 windows,",
        "H = 10, RK4; batch 32 and 128 time part of their steps per epoch, scaled to an epoch.",
        "",
        "| threads | pendulum batch | reference s/epoch | stage-wise s/epoch | fused s/epoch | fused / stage-wise "
        "| 2000 epochs, fused |",
        "|---|---|---|---|---|---|---|",
    ]
    for run in r["runs"]:
        for batch, x in run["pendulum"].items():
            sec = x["seconds_per_epoch"]
            out.append(f"| {run['threads']} | {batch} | {sec['reference']:.2f} | {sec['stagewise']:.2f} | "
                       f"{sec['fused']:.2f} | {x['fused_over_stagewise']:.2f}x | "
                       f"{x['projected_2000_epochs_min']['fused']:.0f} min |")
    out += ["", "The puppet (learned actuation B_theta(q), a 351 x 64 x 64 x 1053 network inside the recursion, which",
            "the fused path does not cover: its epoch is large matrix products, not bookkeeping) trains on the",
            "stage-wise path:", "",
            "| threads | reference s/epoch | stage-wise s/epoch | speed-up | 4800 epochs |", "|---|---|---|---|---|"]
    for run in r["runs"]:
        x = run["puppet"]
        sec = x["seconds_per_epoch"]
        out.append(f"| {run['threads']} | {sec['reference']:.2f} | {sec['stagewise']:.2f} | "
                   f"{x['stagewise_over_reference']:.2f}x | {x['projected_4800_epochs_h']['stagewise']:.1f} h |")
    e = r["ensemble"]
    ks = list(e["128"]["seconds_per_epoch"])
    out += ["", "### Several models per step", "",
            "K models of one architecture (other seeds, learning rates...) in one fused pass and one backward, each",
            "with its own optimiser (`rolnn.core.training.train_ensemble`; each model's loss and gradients equal",
            "those it has alone, to round-off, tested in float64). One thread: seconds per epoch of all K, and the",
            "throughput per model relative to K = 1.", "",
            "| batch | " + " | ".join(f"K = {k}" for k in ks) + " |", "|---|" + "---|" * len(ks)]
    for batch in ("32", "128"):
        row = e[batch]
        out.append(f"| {batch} | " + " | ".join(f"{row['seconds_per_epoch'][k]:.2f} s "
                                                 f"({row['throughput_per_model_vs_k1'][k]:.2f}x)" for k in ks) + " |")
    t3 = e["three_seeds_batch128"]
    out += ["", f"Three seeds of batch 128 in one ensemble: {t3['seconds_per_epoch']:.2f} s per epoch, "
            f"{t3['over_one_fused']:.2f}x the time of one seed on the fused path and {t3['over_one_stagewise']:.2f}x "
            "the time of one seed on the stage-wise path. With the fixed cost of a step removed, the arithmetic per "
            "window sets the time, so K models cost nearly K times one.", ""]
    prof = r["profile"]
    out += ["### Where a step's time goes", "",
            "One optimiser step, one thread, a fresh pendulum model on the paper windows [ms]: the compiled kernels",
            "(timed by wrappers), torch operators and Python / dispatch / autograd (the rest of loss + backward,",
            "split by the aten operators' share of self time under `torch.profiler`), the optimiser (Riemannian",
            "Adam with the biorthogonal projection); per RK4 stage: loss + backward over the 4 H = 40 stages.", "",
            "| ms | " + " | ".join(f"{x['path'].replace('stagewise', 'stage-wise')} {x['batch_size']}"
                                    for x in prof.values()) + " |",
            "|---|" + "---|" * len(prof)]
    for key, label in (("step_ms", "step"), ("numba_ms", "numba kernels"), ("torch_ops_ms", "torch operators"),
                       ("python_dispatch_ms", "Python, dispatch"), ("optimizer_ms", "optimiser"),
                       ("per_stage_ms", "per RK4 stage"), ("numba_per_stage_ms", "kernels per stage")):
        out.append(f"| {label} | " + " | ".join(f"{x[key]:.2f}" if "stage" in key else f"{x[key]:.1f}"
                                                for x in prof.values()) + " |")
    out += ["", "## Derivatives", "", "| what | measured |", "|---|---|",
            f"| d rho and d2rho[qd, qd], batch 1000: closed form vs `torch.func` | {r['encoder_jet_closed_ms']:.1f} ms "
            f"vs {r['encoder_jet_torch_func_ms']:.1f} ms ({r['encoder_speedup']:.0f}x; agree to "
            f"{r['encoder_max_abs_diff']:.0e}) |",
            f"| dM/dz, batch 1000: closed form vs `torch.func` jacfwd of `matrix_exp` | "
            f"{r['mass_derivative_closed_ms']:.1f} ms vs {r['mass_derivative_torch_func_ms']:.1f} ms "
            f"({r['mass_speedup']:.1f}x) |", ""]
    return out


if __name__ == "__main__":
    sys.exit(main())
