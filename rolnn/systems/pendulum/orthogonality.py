"""The orthogonality chapter (02b, DESIGN section 9): tables, seed statistics and findings of the coupling sweep.

Everything here reads the committed results (``results/orthogonality.json``, the sweep's summary, and the training
results of the committed runs); nothing trains. The tables are markdown strings; :func:`findings` returns the
chapter's :class:`~rolnn.evaluation.Claim` records, with the thresholds that decide them.
"""

from __future__ import annotations

import numpy as np

from rolnn.evaluation import Claim
from rolnn.evaluation.claims import EUCLIDEAN_SHARE, MOVE_DEG, RESIDUAL_TARGET_DEG
from rolnn.systems.pendulum.sweep import task_rows
from rolnn.systems.pendulum.sweep_tasks import CHANGES, RECIPE

SEEDS = (0, 1, 2, 3, 4)
"""The training seeds the chapter reads."""
HEADLINE = (("regulation", "paper_gains"), ("regulation", "designed_gains"), ("tracking", "paper_gains"),
            ("tracking", "designed_gains"))
"""The control headline numbers of each task (rolnn.systems.pendulum.experiments.control_headline)."""
SOURCE = "executed/02b_orthogonality"



def overview(summary: dict) -> tuple[list[dict], int, list[int], str]:
    """The recipe's tasks (seed 0), the common budget every task reached, the budgets, and a markdown paragraph."""
    rows = task_rows(summary)
    failures = summary.get("coupling_sweep", {}).get("failures", {})
    budget = sorted({r["epochs"] for r in rows})
    common = min(budget) if budget else 0  # compared at the budget every task reached (its snapshot there)
    text = (f"Recipe of every task: the paper run's (batch {RECIPE['batch_size']}, AMSGrad, the paper's learning "
            f"rates, 4000 windows of H = 10), seed 0; compared at {common} epochs (runs trained longer: "
            f"{', '.join(str(b) for b in budget[1:]) or 'none'}). Finished tasks: "
            f"{len(summary.get('coupling_sweep', {}).get('results', {}))}; failed: "
            + (", ".join(f"`{k}` ({v})" for k, v in failures.items()) if failures else "none") + ".")
    return rows, common, budget, text


def sweep_arrays(rows: list[dict], exact: dict, common: int) -> dict[str, np.ndarray]:
    """The arrays of :func:`rolnn.systems.pendulum.plots.plot_orthogonality_sweep`: coupling (T,), exact and
    learned (T, 3) (median, q25, q75, the learned at ``common`` epochs), and the RO-LNN / PD ratio and lift floor
    (T,) of the tasks trained exactly ``common`` epochs (their final model; NaN otherwise)."""
    same = [r["epochs"] == common for r in rows]
    at = [r["by_epoch_stats"][common] for r in rows]
    return {"coupling": np.array([r["coupling"] for r in rows]),
            "exact": np.array([[exact[str(r["coupling"])][k] for k in ("median", "q25", "q75")]
                               for r in rows]).reshape(-1, 3),
            "learned": np.array([[a[k] for k in ("median", "q25", "q75")] for a in at]).reshape(-1, 3),
            "ratio": np.array([r["ratio_to_pd"] if ok else np.nan for r, ok in zip(rows, same, strict=True)]),
            "floor": np.array([r["lift_floor"] if ok else np.nan for r, ok in zip(rows, same, strict=True)])}


def sweep_table(rows: list[dict], common: int) -> str:
    """Markdown: per coupling the exact and learned residual, the control ratio, lift floor, RMSE, training time."""
    out = []
    for r in rows:
        a, ok = r["by_epoch_stats"][common], r["epochs"] == common
        rmse = r["reconstruction_rmse"]
        cells = (f"{r['ratio_to_pd']:.2f} | {100 * r['lift_floor']:.0f} % | {rmse.get('q', float('nan')):.4f} / "
                 f"{rmse.get('qd', float('nan')):.3f}" if ok else f"(at {r['epochs']} epochs, below) | | ")
        out.append(f"| {r['coupling']:g} | {r['exact']['median']:.2f} deg | {a['median']:.2f} deg "
                   f"({a['q25']:.1f}-{a['q75']:.1f}) | {cells} | {r['training_minutes']:.0f} min |")
    return (f"| coupling | exact Euclidean-orthogonal: median | learned at {common} epochs: median (quartiles) | "
            "RO-LNN / PD | lift floor | test RMSE q / qd | training |\n|---|---|---|---|---|---|---|\n"
            + "\n".join(out))


def tail_drop(curve: dict[int, float]) -> float:
    """The fall of a median-residual curve (epoch -> deg) over the last fifth of its epochs [deg]."""
    e = sorted(curve)
    cut = [k for k in e if k <= e[-1] - 0.2 * e[-1]] or e[:1]
    return curve[cut[-1]] - curve[e[-1]]


def convergence_table(rows: list[dict]) -> str:
    """Markdown: per coupling the median residual at the start and the end, and its fall over the last 20 %."""
    return ("| coupling | median at the start | at the end | fall over the last 20 % of the epochs |\n"
            "|---|---|---|---|\n" + "\n".join(f"| {r['coupling']:g} | {r['by_epoch'][min(r['by_epoch'])]:.1f} deg | "
                        f"{r['by_epoch'][max(r['by_epoch'])]:.2f} deg | {tail_drop(r['by_epoch']):.2f} deg |"
                        for r in rows if r["by_epoch"]))


def longer_table(rows: list[dict], common: int) -> str:
    """Markdown: the tasks trained beyond the common budget, their residual per 250-epoch snapshot."""
    longer = [r for r in rows if r["epochs"] > common]
    if not longer:
        return "No task of the sweep has been trained beyond the common budget yet."
    return ("| coupling | epochs | exact Euclidean-orthogonal | learned, per snapshot (median) | RO-LNN / PD | "
            "lift floor |\n|---|---|---|---|---|---|\n" + "\n".join(
                f"| {r['coupling']:g} | {r['epochs']} | {r['exact']['median']:.2f} deg | "
                + ", ".join(f"{e}: {v:.1f}" for e, v in sorted(r["by_epoch"].items())
                            if e % 250 == 0 or e == r["epochs"])
                + f" deg | {r['ratio_to_pd']:.2f} | {100 * r['lift_floor']:.0f} % |" for r in longer))


def committed_curves(paper: dict, coupled: dict) -> dict[str, dict[int, float]]:
    """The median residual per snapshot of the committed runs (their results/training.json), epoch -> deg."""
    def curve(r: dict) -> dict[int, float]:
        return {int(k): v["median_deg"] for k, v in r["residual_angle_deg"].items()}

    return {"paper (coupling 0), committed run": curve(paper), "coupled (coupling 0.4), committed run": curve(coupled)}


def curve_table(curve: dict[int, float], label: str, per_row: int = 8) -> str:
    """Markdown: a curve (epoch -> median residual [deg]) as rows of epochs and values, ``per_row`` epochs a row (so
    that a long curve fits the book's column)."""
    e = sorted(curve)
    chunks = [e[i:i + per_row] for i in range(0, len(e), per_row)] or [[]]
    width = max(len(c) for c in chunks)

    def row(first: str, cells: list[str]) -> str:
        return f"| {first} | " + " | ".join(cells + [""] * (width - len(cells))) + " |"

    lines = [row("epochs", [str(k) for k in chunks[0]]), "|---|" + "---|" * width,
             row(label, [f"{curve[k]:.1f}" for k in chunks[0]])]
    for c in chunks[1:]:
        lines += [row("**epochs**", [f"**{k}**" for k in c]), row(label, [f"{curve[k]:.1f}" for k in c])]
    return "\n".join(lines)


class Baselines:
    """The recipe's runs of every seed (from scratch and fine-tuned), to compare a training change with the recipe
    run of the same seed (the same start and window order) at equal compute or at equal training time."""

    def __init__(self, summary: dict, seeds: tuple[int, ...] = SEEDS) -> None:
        self.scratch = {(r["coupling"], r["seed"]): r for r in task_rows(summary, seeds=seeds)}
        self.fine_tuned = {(r["coupling"], r["seed"]): r for r in task_rows(summary, finetuned=True, seeds=seeds)}

    def _base(self, r: dict, fine_tune: bool) -> dict | None:
        return (self.fine_tuned if fine_tune else self.scratch).get((r["coupling"], r["seed"]))

    def at_compute(self, r: dict, fine_tune: bool = False) -> float | None:
        """The recipe's median residual at ``r``'s equal-compute epoch (None where it has no snapshot there)."""
        b = self._base(r, fine_tune)
        return None if b is None else b["by_epoch"].get(r["compute_epochs"])

    def at_time(self, r: dict, fine_tune: bool = False) -> tuple[int, float] | None:
        """(epoch, median) of the recipe's last snapshot within ``r``'s training time (2 % slack)."""
        b = self._base(r, fine_tune)
        if b is None:
            return None
        within = [e for e in b["by_epoch"] if e * b["training_minutes"] / b["epochs"] <= r["training_minutes"] * 1.02]
        return (max(within), b["by_epoch"][max(within)]) if within else None


def changes_table(summary: dict, base: Baselines, seeds: tuple[int, ...] = SEEDS) -> str:
    """Markdown: every training change of CHANGES against the same seed's recipe, and the fine-tuned recipe."""
    lines = []
    for fine_tune in (True, False):
        for change, (_, what) in CHANGES.items():
            for r in task_rows(summary, change=change, finetuned=fine_tune, seeds=seeds):
                ref, at_time, start = base.at_compute(r, fine_tune), base.at_time(r, fine_tune), r["by_epoch"].get(0)
                how = "fine-tune of the committed model" if fine_tune else "from scratch"
                lines.append(f"| `{change}`: {what} | {r['coupling']:g}, {how}, seed {r['seed']} | "
                             f"{r['epochs']} ({r['compute_epochs']}) | "
                             + (f"{start:.2f} -> " if fine_tune and start is not None else "")
                             + f"{r['learned']['median']:.2f} deg | "
                             + (f"{ref:.2f} deg" if ref is not None else "not run")
                             + " | " + (f"{at_time[1]:.2f} deg (epoch {at_time[0]})" if at_time else "not run")
                             + f" | {r['reconstruction_rmse'].get('q', float('nan')):.4f} | {r['ratio_to_pd']:.2f} | "
                             f"{r['training_minutes']:.0f} min |")
    for r in base.fine_tuned.values():
        lines.append(f"| the recipe | {r['coupling']:g}, fine-tune of the committed model, seed {r['seed']} | "
                     f"{r['epochs']} | {r['by_epoch'].get(0, float('nan')):.2f} -> {r['learned']['median']:.2f} deg | "
                     f"(itself) | (itself) | {r['reconstruction_rmse'].get('q', float('nan')):.4f} | "
                     f"{r['ratio_to_pd']:.2f} | {r['training_minutes']:.0f} min |")
    missing = [f"`{k}`" for k in CHANGES
               if not task_rows(summary, change=k) and not task_rows(summary, change=k, finetuned=True)]
    return ("| change | coupling, start | epochs (recipe epochs of equal compute) | learned median residual | "
            "recipe at equal compute | recipe at equal training time | test RMSE q | RO-LNN / PD | training |\n"
            "|---|---|---|---|---|---|---|---|---|\n" + "\n".join(lines)
            + ("\n\nNot run yet: " + ", ".join(missing) + "." if missing else ""))


def med_range(vals: list[float], fmt: str = "{:.2f}") -> str:
    """"median (lowest-highest)" of ``vals`` (inf: a diverged median run)."""
    v = np.asarray(vals, dtype=float)
    return fmt.format(np.median(v)) + " (" + fmt.format(v.min()) + "-" + fmt.format(v.max()) + ")"


def headline(rs: list[dict]) -> dict | None:
    """Per (task, gains) of HEADLINE: (ratios, diverged runs, seeds) over the seeds of ``rs`` that have them (at
    least two; None if no pair has)."""
    out = {}
    for task, gains in HEADLINE:
        have = [r for r in rs if r.get("control") and "ratio_to_pd" in r["control"][task]]
        if len(have) < 2:
            continue
        ratios = [r["control"][task]["ratio_to_pd"][gains] for r in have]
        div = sum(r["control"][task]["n_diverged"]["rolnn" if gains == "paper_gains" else "rolnn_designed"]
                  for r in have)
        out[(task, gains)] = (ratios, div, [r["seed"] for r in have])
    return out or None


def ratio_cell(r: dict, task: str, gains: str) -> str:
    """One seed's RO-LNN / PD ratio, or why there is none."""
    c = (r.get("control") or {}).get(task, {})
    if "ratio_to_pd" in c:
        return f"{c['ratio_to_pd'][gains]:.2f}"
    return "no test problems" if "error" in c else "not run"


def seed_groups(summary: dict, seeds: tuple[int, ...] = SEEDS) -> tuple[list[tuple[str, float, list[dict]]], dict]:
    """The trainings run with several seeds: (what, coupling, the seeds' rows) for the recipe and each change, and
    the recipe's rows by coupling."""
    by_c: dict[float, list[dict]] = {}
    for r in task_rows(summary, seeds=seeds):
        by_c.setdefault(r["coupling"], []).append(r)
    groups = []
    for what, change in (("the recipe", None), *((f"`{k}`", k) for k in CHANGES)):
        per_c: dict[float, list[dict]] = {}
        for r in task_rows(summary, change=change, seeds=seeds):
            per_c.setdefault(r["coupling"], []).append(r)
        groups += [(what, cc, rs) for cc, rs in sorted(per_c.items()) if len(rs) > 1]
    return groups, by_c


def seeds_table(groups: list[tuple[str, float, list[dict]]]) -> str:
    """Markdown: per seeded training the residual and the control ratios over seeds (median and range)."""
    lines = []
    for what, cc, rs in groups:
        h = headline(rs)
        cells = [what, f"{cc:g}", ", ".join(str(r["seed"]) for r in rs),
                 "/".join(str(e) for e in sorted({r["epochs"] for r in rs})),
                 med_range([r["learned"]["median"] for r in rs]) + " deg"]
        for key in HEADLINE:
            if h is None or key not in h:
                cells.append("not run")
                continue
            ratios, div, seeds = h[key]
            cells.append(med_range(ratios) + (f"; {div} of {10 * len(seeds)} runs diverged" if div else "")
                         + ("" if len(seeds) == len(rs) else f" (seeds {', '.join(map(str, seeds))})"))
        lines.append("| " + " | ".join(cells) + " |")
    return ("| training | coupling | seeds | epochs | learned median residual | RO-LNN / PD regulation, paper gains | "
            "regulation, designed gains | tracking, paper gains | tracking, designed gains |\n"
            "|---|---|---|---|---|---|---|---|---|\n" + "\n".join(lines))


def per_seed_table(groups: list[tuple[str, float, list[dict]]]) -> str | None:
    """Markdown: each seed's control ratios and circles (None if no seed has a control headline)."""
    rows = [(what, r) for what, _, rs in groups for r in rs if r.get("control")]
    if not rows:
        return None

    def circles(r: dict) -> str:
        t = r["control"]["tracking"]
        if "reference_sampling" not in t:
            return f"none kept: {t.get('error', '')}"
        s = t["reference_sampling"]
        return f"{s['accepted'] + s['rejected']} / {s['accepted']}"

    body = "\n".join(f"| {what} | {r['coupling']:g} | {r['seed']} | {r['learned']['median']:.2f} deg | "
                     + " | ".join(ratio_cell(r, t, g) for t, g in HEADLINE) + f" | {circles(r)} |" for what, r in rows)
    return ("Per seed (RO-LNN / PD; inf: the median run diverged):\n\n| training | coupling | seed | residual | "
            "reg. paper | reg. designed | track. paper | track. designed | circles drawn / kept |\n"
            "|---|---|---|---|---|---|---|---|---|\n" + body)


def control_failures(summary: dict) -> str | None:
    """Markdown: the tasks whose control headline failed (None if none)."""
    failures = summary.get("coupling_sweep", {}).get("failures", {})
    failed = {k: v for k, v in failures.items() if k.startswith("control:")}
    if not failed:
        return None
    return "Control headline failed for: " + "; ".join(f"`{k[8:]}` ({v})" for k, v in failed.items()) + "."


def findings(summary: dict, rows: list[dict], common: int, exact: dict, coupled: dict, paper_curve: dict[int, float],
             base: Baselines, groups: list, by_c: dict) -> list[Claim]:
    """The chapter's findings as Claim records (status "holds" / "does not hold"):

    - alpha -> pi/2 needs the Euclidean- and M-orthogonal fibres to coincide: every long run at a coupling > 0
      keeps at least EUCLIDEAN_SHARE of the exact Euclidean residual and more than RESIDUAL_TARGET_DEG;
    - per training change, coupling and seed: it moves the fibres (by MOVE_DEG below the recipe at equal compute;
      fine-tuned: also below its start; from scratch: also below every recipe seed there and below the recipe at
      equal training time);
    - per seeded training: the residual below RESIDUAL_TARGET_DEG, and RO-LNN below PD, on every seed.
    """
    out = []
    last = max(coupled["residual_angle_deg"], key=int)
    long_runs = [(f"committed coupled run, epoch {last}", 0.4, coupled["residual_angle_deg"][last]["median_deg"])]
    long_runs += [(f"sweep task {r['name']}, epoch {r['epochs']}", r["coupling"], r["learned"]["median"])
                  for r in rows if r["epochs"] > common and r["coupling"] > 0]
    ok = all(v >= EUCLIDEAN_SHARE * exact[str(float(cc))]["median"] and v > RESIDUAL_TARGET_DEG
             for _, cc, v in long_runs)
    out.append(_finding("alpha -> pi/2 needs the Euclidean-orthogonal and the M-orthogonal fibres to coincide", ok,
                        "; ".join(f"{name}: {v:.1f} deg vs exact Euclidean-orthogonal "
                                  f"{exact[str(float(cc))]['median']:.1f} deg at coupling {cc:g}"
                                  for name, cc, v in long_runs)
                        + f"; committed paper run (coupling 0): {paper_curve[max(paper_curve)]:.2f} deg at epoch "
                        f"{max(paper_curve)}"))

    def seed_floor(r: dict) -> float:  # the recipe seeds' lowest value at the change's budget, where they have one
        vals = [s["by_epoch"][r["compute_epochs"]] for s in by_c.get(r["coupling"], [])
                if r["compute_epochs"] in s["by_epoch"]]
        return min(vals) if vals else float("inf")

    for change in CHANGES:
        for fine_tune in (True, False):
            for r in task_rows(summary, change=change, finetuned=fine_tune, seeds=SEEDS):
                ref = base.at_compute(r, fine_tune)
                if ref is None:
                    continue
                start, at_time = r["by_epoch"].get(0, float("inf")), base.at_time(r, fine_tune)
                v = r["learned"]["median"]
                if fine_tune:
                    moved = v <= ref - MOVE_DEG and v <= start - MOVE_DEG
                else:
                    moved = (v <= ref - MOVE_DEG and v < seed_floor(r) and at_time is not None
                             and v <= at_time[1] - MOVE_DEG)
                how = "fine-tuning the committed model" if fine_tune else "from scratch"
                numbers = f"{v:.2f} deg vs recipe {ref:.2f} deg at {r['compute_epochs']} recipe epochs of equal compute"
                if fine_tune:
                    numbers += f", from {start:.2f} deg"
                elif at_time:
                    numbers += (f"; recipe {at_time[1]:.2f} deg at equal training time (epoch {at_time[0]}); "
                                f"recipe seeds at {r['compute_epochs']} epochs: lowest {seed_floor(r):.2f} deg")
                out.append(_finding(f"the training change {change} moves the fibres toward M-orthogonal at coupling "
                                    f"{r['coupling']:g} ({how}, seed {r['seed']})", moved, numbers))
    variants = {0.0: "paper", 0.4: "coupled"}
    for what, cc, rs in groups:
        if cc not in variants:
            continue
        ep = sorted({r["epochs"] for r in rs})
        seeds_text = ", ".join(str(r["seed"]) for r in rs)
        where = (f"{what.strip('`')}, `{variants[cc]}` variant, training seeds {seeds_text}, "
                 f"{'/'.join(map(str, ep))} epochs")
        angles = [r["learned"]["median"] for r in rs]
        out.append(_finding(f"median residual angle below {RESIDUAL_TARGET_DEG:g} deg on every seed ({where})",
                            max(angles) < RESIDUAL_TARGET_DEG, "median (range) " + med_range(angles) + " deg"))
        for (task, gains), (ratios, div, seeds) in (headline(rs) or {}).items():
            label = {"regulation": "regulation (median final error)",
                     "tracking": "tracking (median time-averaged error)"}[task]
            others = ", ".join(f"seed {r['seed']} {ratio_cell(r, task, gains)}" for r in rs if r["seed"] not in seeds)
            out.append(_finding(
                f"RO-LNN below PD, {label}, {gains.replace('_', ' ')}, on every seed ({where})", max(ratios) < 1.0,
                "RO-LNN / PD median (range) " + med_range(ratios)
                + (f"; {div} of {10 * len(ratios)} RO-LNN runs diverged" if div else "")
                + ("" if len(seeds) == len(rs) else f"; measured on seeds {', '.join(map(str, seeds))} only "
                   f"(the others: {others})")))
    return out


def _finding(claim: str, ok: bool, numbers: str) -> Claim:
    return Claim(claim, bool(ok), numbers, SOURCE, status="holds" if ok else "does not hold")
