"""The recipe study's report (chapter 02): per set-up and seed the scores of the latent dynamics, the tables, the
curves and the text that give the verdict, from the study's results (``results/recipes.json``, ``recipes_long.json``,
``seed_claims.json``, written by :mod:`rolnn.systems.pendulum.recipes`).
"""

from __future__ import annotations

import numpy as np

from rolnn.systems.pendulum.recipes_study import (
    ADOPTION_RULE,
    PREDICTION_HORIZONS,
    RECIPE,
    adopted_change,
    long_adopted,
)


def _seed_stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def _nominal_clock(result: dict, study: dict) -> tuple[float, float]:
    """A task's nominal clock [min]: where it starts (``two_stage``: after its first stage, the recipe's epochs to
    :func:`~rolnn.systems.pendulum.recipes_study.first_stage_epoch`) and its minutes per epoch, both at the calibrated
    :data:`~rolnn.systems.pendulum.recipes_study.SECONDS_PER_EPOCH`."""
    spe = study["seconds_per_epoch"]
    s = {**RECIPE, **result["task"]["settings"]}
    start = study["first_stage_epoch"] * spe["128x10"] / 60 if result["task"]["name"].startswith("two_stage_") else 0.0
    return start, spe[f"{s['batch_size']}x{s.get('horizon', 10)}"] / 60


def task_metrics(result: dict, study: dict) -> dict[str, float]:
    """The scores of one finished task of the study (validation data): training minutes, nominal (its epochs at the
    calibrated :data:`~rolnn.systems.pendulum.recipes_study.SECONDS_PER_EPOCH`: the equal budget) and as its log
    measured them (``wall_minutes``: other work on the machine slows a task), ``two_stage`` with its first stage (the
    recipe's epochs to
    :func:`~rolnn.systems.pendulum.recipes_study.first_stage_epoch` at the calibrated time), the median residual
    angle [deg], the final snapshot's latent dynamics (a, b), the feedforward error on the validation circles (c),
    the open-loop joint-angle error and motion at each horizon (d), and RO-LNN / PD regulation and tracking ratios
    (paper and designed gains)."""
    first, per = _nominal_clock(result, study)
    # the budget: epochs at the calibrated time per epoch; and the wall time the task's log measured
    minutes = first + result["epochs"] * per
    wall = first + result["training_seconds"] / 60
    last = str(max(int(e) for e in result["dynamics_by_epoch"]))
    dyn = result["dynamics_by_epoch"][last]
    pred = result["final_prediction_joint_angles_rad"]
    out = {"minutes": minutes, "wall_minutes": wall, "epochs": float(result["epochs"]),
           "angle_deg": result["learned_residual_deg"]["median"],
           **{k: float(v) for k, v in dyn.items()}}
    for h in PREDICTION_HORIZONS:
        if h in pred:
            out[f"prediction_{h}"] = float(pred[h]["error"])
            out[f"motion_{h}"] = float(pred[h]["motion"])
    ctl = result.get("control") or {}
    for task in ("regulation", "tracking"):
        block = ctl.get(task, {})
        for gains in ("paper_gains", "designed_gains"):
            out[f"{task}_{gains}"] = float(block.get("ratio_to_pd", {}).get(gains, float("nan")))
    ff = ctl.get("tracking", {}).get("feedforward_error", {})
    out["feedforward_error"] = float(ff.get("median_relative", float("nan")))
    out["feedforward_nominal"] = float(ff.get("nominal_median_relative", float("nan")))
    return out


def study_rows(study: dict) -> dict[str, dict]:
    """Per change of the study, in :data:`~rolnn.systems.pendulum.recipes_study.STUDY` order: the seeds finished and,
    per metric of :func:`task_metrics`,
    the median, min and max over them (``metrics``), with each seed's values (``by_seed``)."""
    rows = {}
    for change in study["changes"]:
        found = {int(r["task"]["seed"]): task_metrics(r, study) for name, r in study["results"].items()
                 if name.rsplit("_s", 1)[0] == change}
        if not found:
            continue
        keys = next(iter(found.values())).keys()
        rows[change] = {"seeds": sorted(found), "by_seed": {s: found[s] for s in sorted(found)},
                        "metrics": {k: _seed_stats([found[s][k] for s in found]) for k in keys}}
    return rows


def _cell(m: dict[str, float], fmt: str, scale: float = 1.0) -> str:
    if np.isnan(m["median"]):
        return "n/a"
    lo, hi = (f"{scale * m[k]:{fmt}}" for k in ("min", "max"))
    return f"{scale * m['median']:{fmt}} [{lo}, {hi}]"


def study_table(rows: dict[str, dict]) -> str:
    """Markdown: one column per change, one row per score, median over seeds [min, max]: the scores of
    :func:`task_metrics` (a control ratio of inf: that seed's median RO-LNN run diverged). Transposed (scores as
    rows) so that a study of many scores fits the book's column."""
    cols: dict[str, list[str]] = {}
    for change, r in rows.items():
        m = r["metrics"]
        pred = " / ".join(f"{m[f'prediction_{h}']['median']:.2f}" for h in PREDICTION_HORIZONS
                          if f"prediction_{h}" in m)
        cols[change] = [str(len(r["seeds"])), f"{m['minutes']['median']:.1f} / {m['wall_minutes']['median']:.1f}",
                        f"{m['epochs']['median']:.0f}", _cell(m["angle_deg"], ".1f"),
                        _cell(m["gravity_norm_ratio"], ".2f"), _cell(m["gravity_cosine"], ".2f"),
                        f"{_cell(m['gravity_acceleration_error'], '.0f', 100)} %",
                        f"{_cell(m['acceleration_error'], '.0f', 100)} %",
                        f"{_cell(m['feedforward_error'], '.0f', 100)} %", pred,
                        _cell(m["regulation_paper_gains"], ".2f"), _cell(m["tracking_paper_gains"], ".2f")]
    names = ["seeds", "minutes (budget / measured)", "epochs", "residual angle [deg]", "(a) gravity norm ratio",
             "(a) cosine", "(a) error of M^-1 g", "(b) acceleration error", "(c) feedforward error on the circles",
             "(d) joint-angle error after 0.1 / 0.5 / 1 s [rad]", "regulation RO-LNN / PD (paper gains)",
             "tracking RO-LNN / PD (paper gains)"]
    head = "| score | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols) + "\n"
    return head + "\n".join(f"| {name} | " + " | ".join(c[i] for c in cols.values()) + " |"
                             for i, name in enumerate(names))


def study_curves(study: dict) -> dict[str, dict[int, list[tuple[float, dict]]]]:
    """Per change and seed, the snapshots of the task as (training minutes, latent dynamics with the residual angle
    ``angle_deg``), in order; minutes are nominal (epochs x
    :data:`~rolnn.systems.pendulum.recipes_study.SECONDS_PER_EPOCH`), ``two_stage`` offset by its first stage."""
    out: dict[str, dict[int, list]] = {}
    for name, r in study["results"].items():
        change, seed = name.rsplit("_s", 1)
        offset, per = _nominal_clock(r, study)
        pts = [(offset + int(e) * per, {**d, "angle_deg": r["learned_residual_deg_by_epoch"][e]["median"]})
               for e, d in sorted(r["dynamics_by_epoch"].items(), key=lambda kv: int(kv[0]))]
        out.setdefault(change, {})[int(seed)] = pts
    return out


GRAVITY_GOAL = 0.10
"""Issue 30's goal for the median gravity-acceleration error M^-1 g (test states, at convergence)."""


def study_text(study: dict, rows: dict[str, dict]) -> str:
    """The study's verdict for the learning chapter, with its numbers: the budget, how far each change moved the
    latent dynamics, and the adopted one (:data:`~rolnn.systems.pendulum.recipes_study.ADOPTION_RULE`), against the
    recipe and the goal."""
    base = rows["recipe"]["metrics"]
    adopted = adopted_change(rows)
    best = rows[adopted]["metrics"]

    def g(m: dict) -> str:
        e = m["gravity_acceleration_error"]
        return f"{100 * e['median']:.0f} % (seeds {100 * e['min']:.0f}-{100 * e['max']:.0f} %)"

    order = sorted(rows, key=lambda c: rows[c]["metrics"]["gravity_acceleration_error"]["median"])
    ranking = ", ".join(f"{c} {100 * rows[c]['metrics']['gravity_acceleration_error']['median']:.0f} %" for c in order)
    n_goal = sum(v["gravity_acceleration_error"] < GRAVITY_GOAL for v in rows[adopted]["by_seed"].values())
    rule = (f"The adoption rule (among the set-ups that beat the recipe on every seed, with a residual angle "
            f"within {ADOPTION_RULE['angle_margin_deg']:g} deg of the recipe's, the lowest error) ")
    if adopted == "recipe":
        rule += ("adopts **no change**: none beats the recipe on every seed, so the differences are within the "
                 "seeds' spread and the recipe stays.")
    else:
        rule += (f"picks **{adopted}**: {g(best)}, residual angle {best['angle_deg']['median']:.1f} deg against "
                 f"the recipe's {base['angle_deg']['median']:.1f} deg.")
    control = ", ".join(
        f"{c} {rows[c]['metrics']['regulation_paper_gains']['median']:.2f} / "
        f"{rows[c]['metrics']['tracking_paper_gains']['median']:.2f}" for c in rows)
    return (
        f"**Recipe study** ({len(rows)} set-ups x {len(study['seeds'])} seeds, from scratch, "
        f"{study['budget_minutes']:g} min of one core each, scored on validation states and the validation control "
        f"problems of seed {study['validation_control_seed']}; never on this chapter's test set). After "
        f"{study['budget_minutes']:g} min the recipe's latent gravity acceleration M^-1 g errs by {g(base)}; "
        f"ranked by that error (median over seeds): {ranking}. {rule} RO-LNN / PD on the validation problems "
        f"(regulation / tracking, paper gains, medians over seeds; inf: the median run diverged): {control}. The "
        f"goal of a gravity error below {100 * GRAVITY_GOAL:.0f} % is met by {n_goal} of "
        f"{len(rows[adopted]['seeds'])} seeds of {adopted} at this budget. This compares how fast each set-up "
        "moves the dynamics at a budget far below convergence (the committed paper run trained 3000 epochs, "
        "about 66 min); it is not the converged result.")


# ----------------------------------------------------------------------------- the longer comparison
def long_text(long: dict, rows: dict[str, dict], short_rows: dict[str, dict] | None = None) -> str:
    """The verdict of the longer comparison (:func:`~rolnn.systems.pendulum.recipes_long.long_study` read by
    :func:`study_rows`) for the learning
    chapter: the budget, each set-up's gravity-acceleration error and residual angle over seeds, the seeds that
    diverged, the adoption rule applied at this budget, and (``short_rows``, the 6-min study) how far each moved
    since."""
    adopted = long_adopted(long, rows)
    diverged = long.get("diverged", {})
    lost = "".join(f" **{n.rsplit('_s', 1)[0]} seed {n.rsplit('_s', 1)[1]} diverged**: "
                   f"{e.split('diverged: ', 1)[1].split(' (')[0]} (it is scored on its other seeds and cannot be "
                   "adopted)." for n, e in diverged.items())
    untrained = [f"{c} seed {s}" for c in rows for s in long["seeds"]
                 if s not in rows[c]["seeds"] and f"{c}_s{s}" not in long.get("failures", {})]
    if untrained:
        lost += (f" Not trained to epoch {long['epoch']} yet (their runs resume with `converge`): "
                 f"{', '.join(untrained)}.")

    def g(c: str, rs: dict) -> str:
        e = rs[c]["metrics"]["gravity_acceleration_error"]
        return f"{100 * e['median']:.0f} % ({100 * e['min']:.0f}-{100 * e['max']:.0f} %)"

    per = "; ".join(
        f"{c} (seeds {', '.join(map(str, rows[c]['seeds']))}): M^-1 g error {g(c, rows)}, residual angle "
        f"{rows[c]['metrics']['angle_deg']['median']:.1f} deg, "
        f"regulation / tracking RO-LNN / PD {rows[c]['metrics']['regulation_paper_gains']['median']:.2f} / "
        f"{rows[c]['metrics']['tracking_paper_gains']['median']:.2f}" for c in rows)
    since = ""
    if short_rows:
        since = " Since the 6-min study the median errors went " + ", ".join(
            f"{c} {100 * short_rows[c]['metrics']['gravity_acceleration_error']['median']:.0f} -> "
            f"{100 * rows[c]['metrics']['gravity_acceleration_error']['median']:.0f} %"
            for c in rows if c in short_rows) + "."
    n_goal = sum(v["gravity_acceleration_error"] < GRAVITY_GOAL for r in rows.values() for v in r["by_seed"].values())
    verdict = ("**no change is adopted** at this budget either: none beats the recipe on every seed"
               if adopted == "recipe" else f"**{adopted}** qualifies at this budget: it beats the recipe on every "
               "seed with a residual angle within the margin")
    return (f"**The longer comparison** ({', '.join(rows)} x seeds {', '.join(map(str, long['seeds']))}, at epoch "
            f"{long['epoch']}: {long['budget_minutes']:.1f} min of one core at the calibrated time per epoch, equal "
            "for the three; the recipe's seeds are the committed `paper` run and the seed runs at their epoch-"
            f"{long['epoch']} snapshots, the changes continue their study tasks; scored like the study, on validation "
            f"data only, {long['control_trials']} control problems per task).{lost} Medians over the scored seeds "
            f"[range]: {per}. By "
            f"the study's adoption rule {verdict}.{since} The goal of a gravity error below "
            f"{100 * GRAVITY_GOAL:.0f} % is met by {n_goal} of {sum(len(r['seeds']) for r in rows.values())} runs "
            "at this budget.")


# ----------------------------------------------------------------------------- claims per training seed
def seed_table(summary: dict) -> str:
    """Markdown: per training seed of :func:`~rolnn.systems.pendulum.recipes_long.seed_claims` its run and epoch, the
    residual angle and the gravity-
    acceleration error on the validation set at that epoch, whether the convergence rule asks to train on, and the
    headline control ratios (RO-LNN / PD, paper gains) on the chapters' test problems."""
    from rolnn.plotting import controller_label

    rows = []
    for s, r in summary["runs"].items():
        v = r.get("validation", {})
        e = str(r["epoch"])
        reg, trk = r["regulation_final_median"], r["tracking_time_average_median"]
        lowest = min(trk, key=trk.get)
        angle = v.get("residual_deg", {}).get(e)
        grav = v.get("gravity_acceleration_error", {}).get(e)
        rows.append(f"| {s} | `{r['run']}` | {r['epoch']} | {'-' if angle is None else f'{angle:.1f}'} | "
                    f"{'-' if grav is None else f'{100 * grav:.0f}'} | "
                    f"{'-' if 'continue' not in v else ('train on' if v['continue'] else 'converged')} | "
                    f"{reg['rolnn'] / reg['pd']:.2f} | {trk['rolnn'] / trk['pd']:.2f} | "
                    f"{controller_label(lowest)} |")
    return ("| training seed | run | epoch | residual angle, validation [deg] | $M^{-1}g$ error, validation [%] | "
            "the rule | regulation RO-LNN / PD | tracking RO-LNN / PD | lowest tracking error |\n"
            "|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows))


def seed_text(summary: dict) -> str:
    """Markdown: what :func:`seed_table` shows and, per control claim of chapters 03-04, on how many training seeds
    it holds (the claims page lists each seed's numbers)."""
    seeds = list(summary["runs"])
    train_on = [s for s, r in summary["runs"].items() if r.get("validation", {}).get("continue")]
    holds = "; ".join(f"{r['claim']}: {r['holds']} of {r['of']}" for r in seed_claims_rows(summary))
    return (f"**The recipe over {len(seeds)} training seeds** ({summary.get('change', '?')} set-up; seeds "
            f"{', '.join(seeds)}; each seed draws its own windows and initialisation, the data are the same). Each "
            "seed's model is scored on the validation set (angle, gravity acceleration) and on the chapters' test "
            f"problems ({summary['n_trials']} per task, paper gains in the table). The rule still asks to train on "
            f"for seed{'s' if len(train_on) != 1 else ''} {', '.join(train_on) or 'none'}. On how many seeds each "
            f"control claim holds: {holds}.")


def seed_claims_rows(summary: dict) -> list[dict]:
    """Per claim of :func:`~rolnn.systems.pendulum.recipes_long.seed_claims`: its text, "holds on k of n" and each
    seed's numbers."""
    rows = []
    for name, k in summary["holds"].items():
        numbers = {s: next(c for c in r["claims"] if c["claim"] == name)["numbers"]
                   for s, r in summary["runs"].items()}
        rows.append({"claim": name, "holds": k, "of": summary["n_seeds"], "numbers": numbers})
    return rows


# ----------------------------------------------------------------------------- training a set-up by the rule
