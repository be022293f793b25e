"""The puppet chapter's tables and text (Markdown) of the experiment's and the checks' numbers.
"""

from __future__ import annotations

import statistics

from rolnn.evaluation.claims import prediction_text
from rolnn.plotting import controller_label
from rolnn.systems.puppet.ablations import final_ratios, validation_ratio
from rolnn.systems.puppet.config import PUPPET_U_MAX, PuppetRegulationSettings
from rolnn.systems.puppet.experiments import LABELS


def regulation_table_note(settings: PuppetRegulationSettings) -> str:
    """What the columns of :func:`regulation_table` mean."""
    return (f"Final: the mean over the last 1 s of the {settings.duration:.0f} s run; first time at 20 %: the first "
            f"time the distance falls to 20 % of its initial value; saturated: the steps at the velocity limit "
            f"({PUPPET_U_MAX} rad/s); the miscalibrated replay scales the commands by {settings.miscalibration}.")


def gain_sweep_table(sweep: dict, chosen: float | None = None) -> str:
    """Markdown: final distance per validation reference for each gain scale k of :func:`choose_gain_scale`; with
    the ``chosen`` k, a sentence saying so, and whether it lies at an edge of the grid (the best k may then lie
    beyond it; below the lower edge the feedback vanishes and only the learned potential compensation remains)."""
    n = len(next(iter(sweep.values()))["final_mm"]) if sweep else 0
    rows = "\n".join(f"| {k} | {', '.join('diverged' if f is None else f'{f:.1f}' for f in v['final_mm'])} |"
                     for k, v in sweep.items())
    out = f"| k | final distance on the {n} validation references [mm] |\n|---|---|\n{rows}"
    if chosen is not None and sweep:
        if len(sweep) == 1:
            where = ", the grid's only point."
        elif chosen == min(sweep):
            where = (", the grid's lower edge: the best k may lie below it, towards k -> 0, where the feedback "
                     "vanishes and only the learned potential compensation remains.")
        elif chosen == max(sweep):
            where = ", the grid's upper edge: the best k may lie beyond it."
        else:
            where = ", inside the grid."
        out += f"\n\nChosen on these validation references: k = {chosen}{where}"
    return out


def regulation_table(summary: list[dict]) -> str:
    """Markdown: per reference and controller the initial and final distance, the time to 20 %, the final |u|
    and the saturated fraction (:func:`regulation_summary`)."""
    rows = []
    for i, e in enumerate(summary):
        for name, c in e["controllers"].items():
            fin = "diverged" if c["diverged"] else f"{c['final_mm']:.1f}"
            t20 = "-" if c["time_to_20pct_s"] is None else f"{c['time_to_20pct_s']:.2f}"
            u = "-" if c["final_abs_u"] is None else f"{c['final_abs_u']:.3f}"
            sat = "-" if c["saturated_fraction"] is None else f"{100 * c['saturated_fraction']:.0f} %"
            label = controller_label(name, LABELS)
            rows.append(f"| {i + 1} | {label} | {c['initial_mm']:.1f} | {fin} | {t20} | {u} | {sat} |")
    head = "| ref | controller | initial [mm] | final [mm] | first time at 20 % [s] | final ‖u‖ [rad/s] | saturated |"
    return head + "\n|---|---|---|---|---|---|---|\n" + "\n".join(rows)


def snapshot_table(rows: list[dict]) -> str:
    """Markdown: the step-response check per snapshot (:func:`snapshot_scan`)."""
    body = "\n".join(
        f"| {e['snapshot']} | {e['epoch']} | diverged | | | {e['median_potential_force']:.1e} |" if "diverged" in e else
        f"| {e['snapshot']} | {e['epoch']} | {e['median_cos']:.2f} | {100 * e['fraction_cos_above_0.5']:.0f} % | "
        f"{e['median_latent_cos']:.2f} | {e['median_potential_force']:.1e} |" for e in rows)
    return ("| snapshot | epoch | median cosine (keypoints) | cosines > 0.5 | median cosine (latent) | "
            "median potential force $\\lVert g \\rVert$ |\n|---|---|---|---|---|---|\n" + body)


def model_checks_text(checks: dict) -> str:
    """Markdown: one paragraph with the numbers of :func:`model_checks`."""
    a, p = checks["actuation"], checks["prediction"]
    last = p["horizons_s"][-1]
    lost = a.get("n_diverged", 0)
    lost_text = (f" **{lost} of the {a['n_scored']} step rollouts diverged** (each counted as cosine -1, the "
                 "worst: the book's rule for diverged runs)." if lost else "")
    return (
        f"Step responses ({a['n_scored']} commands that move the puppet): median cosine {a['median_cos']:.2f} on the "
        f"keypoints ({a['median_latent_cos']:.2f} in the latent space), {100 * a['fraction_cos_above_0.5']:.0f} % of "
        f"the cosines above 0.5, median length ratio {a['median_ratio']:.2f}; under u = 0 over the same "
        f"{a['seconds']:g} s the model drifts by "
        f"{', '.join('diverged' if d is None else f'{d:.1f}' for d in a['model_drift_mm'])} mm from its "
        f"start (the simulation: {', '.join(f'{d:.2f}' for d in a['true_drift_mm'])} mm).{lost_text} "
        f"Open-loop prediction after {last:g} s: error "
        f"{prediction_text(p, unit=' mm')} against a motion of "
        f"{', '.join(f'{row[-1]:.0f}' for row in p['motion_mm'])} mm (per reference pulse; at the start the error "
        f"is the reconstruction of the initial pose, {p['initial_error_mm'][0]:.1f} mm)." + diverged_text(p))


def diverged_text(p: dict) -> str:
    """A sentence naming the reference pulses whose open-loop prediction diverged, and when ("" where none)."""
    at = [(i + 1, d) for i, d in enumerate(p.get("diverged_at_s") or []) if d is not None]
    if not at:
        return ""
    return (" **The latent rollout diverged** on the pulse of " + ", ".join(
        f"reference {i} at t = {d:.2f} s" for i, d in at) + ": from there its prediction is not finite, and it "
        "counts as infinitely bad (the book's one rule for diverged runs).")


def data_summary_text(s: dict) -> str:
    """Markdown, two bullets with the numbers of :func:`data_summary`."""
    e = s["interpolation_error_mm"]
    return (f"- {s['n_runs']} runs of 10 s simulated in {s['simulation_seconds']} s; largest mean keypoint distance "
            f"from the start {s['max_mean_keypoint_distance_mm']:.0f} mm; PCA of the motion: {s['pca_components_99']} "
            f"components for 99 % of the variance.\n- The 4 Hz recording interpolated to the training rate against the "
            f"simulation: mean keypoint error {e['mean']:.2f} mm, 99th percentile {e['p99']:.1f} mm, max "
            f"{e['max']:.1f} mm.")


def model_summary_text(s: dict, snapshot: str, epoch: int, epochs: int) -> str:
    """Markdown, three bullets with the numbers of :func:`model_summary`."""
    f, r = s["final_loss"], s["reconstruction_mm"]
    forces = ", ".join(f"{k} {v:.2e}" for k, v in s["latent_term_scales"].items())
    return (f"- Model `{snapshot}.pt`: epoch {epoch} of {epochs}, {s['training_hours']:.2f} h of training on a 2-core "
            f"CPU; loss {f['total']:.4f} (AE {f['ae']:.4f}, LNN,d {f['lnn_latent']:.2e}, LNN,n {f['lnn_full']:.4f}).\n"
            f"- Median learned latent forces over the data: {forces} (input: per rad/s of command, the largest "
            f"singular value of $d\\varphi^\\intercal B_\\theta$).\n- Reconstruction of the simulated keypoints: mean "
            f"{r['mean']:.2f} mm, 95th percentile {r['p95']:.2f} mm (the motion itself: mean "
            f"{s['motion_mm_mean']:.1f} mm from the initial pose).")


# ----------------------------------------------------------------------------- choices stored with the model


def seed_rows(seeds: dict[str, dict], results: dict[str, dict], failures: dict[str, dict] | None = None
              ) -> dict[str, dict]:
    """Per ablation with seed runs (:func:`rolnn.systems.puppet.ablations.seed_variants`, scored into
    ``<root>/seeds``): the median step-response cosine and validation ratio of seed 0 (its budget run in
    ``results``, where scored) and of each seed run, by seed; a seed run whose training diverged
    (``failures``, :func:`rolnn.systems.puppet.ablations.training_failures`) has no scores and the epoch it
    diverged at (``training_diverged_epoch``)."""
    rows: dict[str, dict] = {}
    runs = {**{n: ("scored", r) for n, r in seeds.items()}, **{n: ("diverged", d) for n, d in (failures or {}).items()}}
    for name, (kind, r) in runs.items():
        base, _, seed = name.rpartition("_seed")
        row = rows.setdefault(base, {})
        if base in results and 0 not in row:
            row[0] = _seed_score(results[base])
        row[int(seed)] = _seed_score(r) if kind == "scored" else {
            "median_cos": None, "validation_ratio": None, "predictive": False, "training_diverged_epoch": r["epoch"]}
    return {k: dict(sorted(v.items())) for k, v in rows.items()}


def _seed_score(r: dict) -> dict:
    cos = r["actuation"].get("median_cos")
    return {"median_cos": None if cos is None else float(cos), "validation_ratio": float(validation_ratio(r)),
            "predictive": bool(r["predictive"])}


def seed_table(rows: dict[str, dict]) -> str:
    """Markdown: per ablation and training seed its median step-response cosine and validation ratio."""
    if not rows:
        return "No seed runs scored yet (`python -m rolnn.systems.puppet.ablations <name> --seed N`)."
    lines = ["| ablation | seed | step-response median cosine | validation median final / initial |",
             "|---|---|---|---|"]
    for name, by_seed in rows.items():
        for seed, s in by_seed.items():
            if "training_diverged_epoch" in s:
                why = f"training diverged at epoch {s['training_diverged_epoch']} (not scored)"
                lines.append(f"| {name} | {seed} | {why} | {why} |")
                continue
            cos = "diverged" if s["median_cos"] is None else f"{s['median_cos']:.2f}"
            lines.append(f"| {name} | {seed} | {cos} | {s['validation_ratio']:.2f} |")
    return "\n".join(lines)


def seed_check(rows: dict[str, dict], adopted: str | None) -> dict:
    """The seed check of the adoption (issue: the puppet's input map, item 5), from :func:`seed_rows`: per set-up
    with seed runs its validation ratios by seed, how many seeds diverged in training, and the median of the
    ratios over its seeds (a seed whose training diverged counts as inf, the book's rule for diverged runs; an inf
    median is stored as None); the
    set-up with the lowest such median among those with the most seeds, and whether it is ``adopted``, the one the
    rule fixed in advance (seed 0 only) chose; and the highest median step-response cosine of any seed."""
    by_setup: dict[str, dict] = {}
    medians: dict[str, float] = {}
    for name, by_seed in rows.items():
        ratios = {str(k): s["validation_ratio"] for k, s in by_seed.items()}
        medians[name] = float(statistics.median(float("inf") if r is None else r for r in ratios.values()))
        by_setup[name] = {"ratios": ratios, "n_seeds": len(ratios),
                          "n_training_diverged": sum("training_diverged_epoch" in s for s in by_seed.values()),
                          "median_ratio_over_seeds": None if medians[name] == float("inf") else medians[name]}
    most = max((v["n_seeds"] for v in by_setup.values()), default=0)
    full = [n for n, v in by_setup.items() if v["n_seeds"] == most]
    best = min(full, key=medians.__getitem__) if full else None
    cos = [s["median_cos"] for by_seed in rows.values() for s in by_seed.values() if s["median_cos"] is not None]
    return {"by_setup": by_setup, "n_seeds_compared": most, "lowest_median_over_seeds": best,
            "adopted": adopted, "adopted_is_lowest": best is not None and best == adopted,
            "max_median_cos": max(cos) if cos else None}


def seed_check_text(check: dict, threshold: float) -> str:
    """Markdown: :func:`seed_check` in a paragraph (the ratios by seed, the medians over seeds, whether the
    set-up the rule adopted on seed 0 is also the lowest over its seeds, and the best cosine against
    ``threshold``, the bar for a predictive input map)."""
    if not check["by_setup"]:
        return ""

    def ratios(v: dict) -> str:
        return ", ".join(ratio_text(r, "diverged in training") for r in v["ratios"].values())

    parts = [f"`{n}` {ratios(v)} (median {ratio_text(v['median_ratio_over_seeds'], 'inf')})"
             for n, v in check["by_setup"].items()]
    text = ("**The seed check of the adoption.** Validation median final / initial by seed, and its median over "
            "the seeds, where a seed whose training diverged counts as infinitely bad: " + "; ".join(parts) + ". ")
    adopted, best = check["adopted"], check["lowest_median_over_seeds"]
    if adopted and best and adopted not in check["by_setup"]:
        text += f"The adopted `{adopted}` has no seed runs yet, so its adoption is not checked. "
    elif best and check["adopted_is_lowest"]:
        text += (f"The adopted `{adopted}` also has the lowest median over its {check['n_seeds_compared']} seeds: "
                 "the adoption is not a lucky seed. ")
    elif best:
        text += (f"Over {check['n_seeds_compared']} seeds the lowest median is `{best}`'s, not the adopted "
                 f"`{adopted}`'s: **the adoption, made on seed 0 by the rule fixed in advance, does not survive "
                 "its seed check.** The rule is left as it was fixed (the chapter shows the set-up it adopts); "
                 "ranking by the median over seeds is a change made after the results, so it is reported here "
                 "and not applied. ")
    if check["max_median_cos"] is not None:
        best_cos = check["max_median_cos"]
        text += (f"The highest median step-response cosine of any seed run is {best_cos:.2f}"
                 + (f": at most {threshold} on every seed of every set-up." if best_cos <= threshold else "."))
    return text.strip()


def ratio_text(x: float | None, diverged: str = "diverged") -> str:
    """A final / initial distance ratio to two decimals; ``diverged`` where it is inf or None (a diverged run)."""
    return diverged if x is None or x == float("inf") else f"{x:.2f}"


def exciting_verdict(results: dict[str, dict], seeds: dict[str, dict], threshold: float) -> str:
    """The answer of the exciting-commands test (issue: the puppet's input map), by the rule fixed before it ran: if
    the ``exciting`` set-up's median step-response cosine exceeds ``threshold`` (against the baseline's), the input
    map was unidentifiable from the paper's 18 smooth commands, not unlearnable by the model; on every seed scored,
    or on some only (then it is not shown). Markdown; a sentence that it is not scored yet where it is not."""
    if "exciting" not in results:
        return "The exciting-commands test (`exciting`) is not scored yet."
    by_seed = seeds.get("exciting", {0: _seed_score(results["exciting"])})
    cos = {s: v["median_cos"] for s, v in by_seed.items()}
    base = results.get("baseline", {}).get("actuation", {}).get("median_cos")
    above = [s for s, c in cos.items() if c is not None and c > threshold]
    numbers = ", ".join(f"seed {s} {'diverged' if c is None else f'{c:.2f}'}" for s, c in cos.items())
    base_text = "" if base is None else f" (baseline {base:.2f})"
    head = f"**Exciting commands:** median step-response cosine {numbers}{base_text}, threshold {threshold}. "
    if len(above) == len(cos):
        return head + ("Above it on every seed scored: with commands that excite it, the model learns the input map "
                       "from the same loss and budget. **The input map was unidentifiable from the paper's 18 smooth "
                       "commands, not unlearnable by the model.**")
    if above:
        return head + (f"Above it on seed(s) {', '.join(map(str, above))} only: not shown; the data's excitation "
                       "helps on some seeds, the model does not learn the map reliably.")
    gain = "" if base is None or any(c is None for c in cos.values()) else (
        f" (a change of {min(cos.values()) - base:+.2f} to {max(cos.values()) - base:+.2f} over the baseline)")
    return head + (f"Below it on every seed scored{gain}: exciting the input map does not make the model learn it. "
                   "The map is not (only) unidentifiable from the paper's data; the next tests, a loss on the "
                   "input's effect (`effect`, `effect_low`, `effect_exciting`) and the wrist as a velocity input "
                   "(`bar_input`), are answered below.")


EFFECT_SET_UPS = ("effect", "effect_low", "effect_exciting")
"""The set-ups with a loss on the input's effect (issue: the puppet's input map, item 2)."""


def _cos_text(name: str, r: dict) -> str:
    a = r["actuation"]
    if "diverged" in a:
        return f"`{name}` diverged"
    w = r.get("ablation", {}).get("effect_weight")
    weight = f"w = {w:g}; " if w else ""
    return f"`{name}` {a['median_cos']:.2f} ({weight}latent {a['median_latent_cos']:.2f})"


def later_tests_verdict(results: dict[str, dict], threshold: float, failures: dict[str, dict] | None = None) -> str:
    """The answers of the loss on the input's effect (:data:`EFFECT_SET_UPS`) and of the wrist as a velocity input
    (``bar_input``), by the same rule as the exciting commands (median step-response cosine above ``threshold``
    on the validation rest states), on the set-ups scored so far; those whose training diverged (``failures``, by
    name: the epoch) and the unscored ones are named. Markdown."""
    failures = failures or {}

    def verdict(names: tuple[str, ...], label: str, yes: str, no: str) -> str:
        done = [n for n in names if n in results]
        failed = [n for n in names if n in failures and n not in results]
        todo = [n for n in names if n not in results and n not in failures]
        head = f"**{label}:** "
        broke = ("Diverged in training, so not scored: " + ", ".join(
            f"`{n}` (non-finite loss at epoch {failures[n]['epoch']})" for n in failed) + ".") if failed else ""
        if not done:
            return " ".join(t for t in (head + (f"not scored yet ({', '.join(f'`{n}`' for n in todo)})." if todo
                                                else "no set-up scored."), broke) if t)
        above = [n for n in done if results[n]["actuation"].get("median_cos", float("-inf")) > threshold]
        text = head + "median step-response cosine " + "; ".join(_cos_text(n, results[n]) for n in done)
        text += f", threshold {threshold}. " + (f"Above it on {', '.join(f'`{n}`' for n in above)}: {yes}"
                                                 if above else no)
        if broke:
            text += " " + broke
        if todo:
            text += f" Not scored yet: {', '.join(f'`{n}`' for n in todo)}."
        return text

    return "\n\n".join([
        verdict(EFFECT_SET_UPS, "A loss on the input's effect",
                "with a term on the input's effect the model learns the map; the paper's loss was the obstacle.",
                "Below it on every set-up scored: the term on the input's effect does not make the model learn the "
                "map at this budget."),
        verdict(("bar_input",), "The wrist as a velocity input (ours)",
                "with the bar's angles as a known state the model learns the strings' pull; the paper's force "
                "model of the input was the obstacle.",
                "Below it: the bar's angles as a known state do not make the model learn the strings' pull at "
                "this budget.")])


def table(results: dict[str, dict]) -> str:
    """Markdown: per ablation the median step-response cosine, the prediction error after the longest horizon
    against the motion, and the validation regulation."""
    rows = []
    horizon = None
    for name, r in results.items():
        a, p, g = r["actuation"], r["prediction"], r["regulation"]
        fin = ", ".join("diverged" if f is None else f"{f:.1f}" for f in g["final_mm"])
        initial = ", ".join(f"{i:.0f}" for i in g["initial_mm"])
        cos = ("diverged" if "diverged" in a else
               f"{a['median_cos']:.2f} ({100 * a['fraction_cos_above_0.5']:.0f} % > 0.5)")
        if "diverged" in p:
            pred = "diverged"
        else:
            horizon = p["horizons_s"][-1]
            pred = (prediction_text(p) + " vs "
                    + ", ".join(f"{m[-1]:.0f}" for m in p["motion_mm"]))
        edge = " (grid edge)" if g.get("at_grid_edge") else ""
        rows.append(f"| {name} | {r['epochs']} | {cos} | {pred} | k = {g['kd_full']}{edge}: {initial} -> {fin} "
                    f"(median ratio {validation_ratio(r):.2f}) |")
    after = f"after {horizon:g} s " if horizon is not None else ""
    return (f"| ablation | epochs | step-response median cosine | prediction error vs motion {after}[mm] | "
            "validation regulation [mm] |\n|---|---|---|---|---|\n" + "\n".join(rows))


def status_text(rec: dict, missing: list[str], failures: dict[str, dict] | None = None) -> str:
    """One paragraph: which ablations are scored, which diverged in training (``failures``, by name: the epoch;
    they cannot be scored and are not retried), which are missing (with the command that runs them) and the
    adopted one with its validation ratio."""
    done = list(rec["ablations"])
    text = f"scored: {', '.join(done) or 'none'}"
    if failures:
        text += "; diverged in training (not scored): " + ", ".join(
            f"{n} (non-finite loss at epoch {d['epoch']})" for n, d in failures.items())
    if missing:
        text += (f"; not yet scored: {', '.join(missing)} (python -m rolnn.systems.puppet.ablations "
                 f"{' '.join(missing)})")
    if rec.get("adopted"):
        r = rec["ablations"][rec["adopted"]]
        text += (f"; adopted on the validation references: {rec['adopted']} (median final / initial distance "
                 f"{r['validation_ratio']:.2f})")
    return text


def summary_regulation(summary: list[dict]) -> dict:
    """The RO-LNN runs of a regulation ``summary`` (:func:`rolnn.systems.puppet.experiments.regulation_summary`) as
    a ``regulation`` record (``initial_mm``, ``final_mm``: None where a run diverged), the form that
    :func:`~rolnn.systems.puppet.ablations.final_ratios` and ``validation_ratio`` take."""
    ro = [e["controllers"]["rolnn"] for e in summary]
    return {"initial_mm": [c["initial_mm"] for c in ro],
            "final_mm": [None if c["diverged"] else c["final_mm"] for c in ro]}


def validation_vs_test_text(name: str, result: dict, summary: list[dict], shown: dict | None = None) -> str:
    """One sentence: the adopted set-up's median final / initial distance on the validation references (its
    score, :func:`validation_ratio`) against the same on the test references (``summary``: the test regulation,
    :func:`rolnn.systems.puppet.experiments.regulation_summary`), each with its per-reference ratios. ``shown``:
    where the model regulated on the test references is not the budget run that was scored (a long run's epoch),
    that model's own validation regulation at its chosen gain (``epoch``, ``kd_full``, ``initial_mm``,
    ``final_mm``), which the test ratio is then compared with."""
    test = summary_regulation(summary)
    test_ratios = final_ratios(test)

    def fmt(r: list[float]) -> str:
        return ", ".join(map(ratio_text, r))

    test_median = validation_ratio({"regulation": test})  # the same median, on the test references
    val_median = validation_ratio(result)
    adopted = (f"`{name}` was adopted by its validation score, median final / initial distance {val_median:.2f} "
               f"({fmt(final_ratios(result['regulation']))} on the validation references)")
    if shown is not None:
        own = {"initial_mm": shown["initial_mm"], "final_mm": shown["final_mm"]}
        val_median = validation_ratio({"regulation": own})
        adopted += (f" at its budget, epoch {result['epochs']}; the model shown, epoch {shown['epoch']}, scores "
                    f"{val_median:.2f} ({fmt(final_ratios(own))}) on the same references at its own chosen gain "
                    f"k = {shown['kd_full']}")
    verdict = "at most" if test_median <= val_median else "higher than"
    whose = "that validation score" if shown is not None else "its validation score"
    return (f"{adopted}; on the test references the same ratio is {test_median:.2f} ({fmt(test_ratios)}): "
            f"{verdict} {whose}.")
