"""Chapter 06's report steps that are more than a call: the adopted ablation's section (its regulation, frames,
training and learned-input checks) and the chapter's results record. The notebook calls these and shows what they
return (figures are saved under their names; Markdown is displayed in order)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from rolnn.evaluation.claims import (
    PREDICTIVE_COS,
    PUPPET_REACHED_FRACTION,
    Claim,
    claims_table,
    puppet_diagnosis,
    puppet_regulation_claims,
    training_note,
    with_note,
)
from rolnn.plotting import plot_loss_curves, plot_parameter_norms
from rolnn.systems.puppet import ablations as abl
from rolnn.systems.puppet import adopted as adp
from rolnn.systems.puppet import checks as pc
from rolnn.systems.puppet import choices as ps
from rolnn.systems.puppet import experiments as ex
from rolnn.systems.puppet import plots as pp
from rolnn.systems.puppet import report as pr
from rolnn.systems.puppet.config import PUPPET_PAPER_KD, PUPPET_PAPER_KP, PUPPET_STEP_SECONDS

if TYPE_CHECKING:
    from rolnn.systems.puppet.scene import Puppet


@dataclass
class AdoptedSection:
    """What the adopted ablation's section shows: its name, model (epoch, source, planned epochs), regulation run
    (:func:`rolnn.systems.puppet.adopted.regulate_adopted`), model summary and checks, the figures by the name
    they are saved under, its closed-loop animation (GIF bytes, None without OpenGL) and the Markdown to display."""

    name: str | None
    epoch: int | None = None
    source: str | None = None
    planned: int | None = None
    run: dict | None = None
    summary: dict | None = None
    checks: dict | None = None
    figures: dict[str, Figure] = field(default_factory=dict)
    animation: bytes | None = None
    markdown: list[str] = field(default_factory=list)
    diverged: dict | None = None


def long_run_text(name: str, diverged: dict | None, epoch: int | None = None) -> str:
    """Markdown: the adopted set-up's long run diverged in training (:func:`~rolnn.systems.puppet.adopted.
    long_run_divergence`), where, with the non-finite loss terms, and the epoch of the model shown (``epoch``;
    default its last good checkpoint); "" where it did not diverge."""
    if diverged is None:
        return ""
    bad = re.findall(r"'(\w+)': (?:nan|-?inf)", str(diverged["losses"]))
    terms = f" (non-finite: {', '.join(bad)})" if bad else ""
    last = diverged["last_checkpoint"]
    shown = (f"The adopted model is that checkpoint, epoch {last}" if epoch in (None, last) else
             f"The adopted model is its latest snapshot, epoch {epoch} (the last good checkpoint: epoch {last})")
    return (f"**The long run of `{name}` diverged in training at epoch {diverged['epoch']}**{terms}; a resume from "
            f"its last good checkpoint repeats it (the run is deterministic), so it is reported, not retried. "
            f"{shown}: it never reached the planned epochs.")


def adopted_section(record: dict, results: dict, settings: object, scale: object, baseline_summary: list[dict],
                    distances: dict[str, list[np.ndarray]], t_run: np.ndarray, ref_labels: list[str],
                    times: list[float], render: bool) -> AdoptedSection:
    """The section of the ablation adopted by the rule fixed in advance (``record["adopted"]``,
    :func:`rolnn.systems.puppet.ablations.record`): its model regulated on the chapter's test references with the
    gains chosen on validation (its budget run's choice when the model is that run's, else a new validation sweep
    on ``scale.gain_grid``), against the baseline's ``distances``; its training log; the checks of its learned
    input (with the snapshot scan where ``scale.snapshot_scan``). None adopted: only the sentence that says so."""
    adopted = record["adopted"]
    if adopted in (None, "baseline"):
        return AdoptedSection(None, markdown=["No ablation was adopted over the baseline." if adopted == "baseline"
                                              else "No ablation has been scored yet."])
    ad = abl.ABLATIONS[adopted]
    model, epoch, source = adp.adopted_model(ad)
    budget = epoch == ad.n_epochs and scale.gain_grid == tuple(results[adopted]["grid"])
    run = adp.regulate_adopted(ad, model, settings, scale.gain_grid, baseline_summary,
                               adp.budget_choice(results[adopted]) if budget else None)
    out = AdoptedSection(adopted, epoch, source, run=run, diverged=adp.long_run_divergence(ad))
    edge = " (at the grid's edge)" if run["at_grid_edge"] else ""
    out.markdown.append(f"Adopted: `{adopted}`, `{source}` (epoch {epoch}); gain scale k = {run['kd_full']}{edge}.")
    if out.diverged is not None:
        out.markdown.append(long_run_text(adopted, out.diverged, epoch))
    runs = [r["rolnn"] for r in run["result"].runs]
    both = {"RO-LNN, baseline": distances["rolnn"], f"RO-LNN, {adopted}": [r.distance_mm for r in runs],
            "replay_miscalibrated": distances["replay_miscalibrated"]}
    out.figures["puppet_adopted_distance"] = pp.plot_puppet_distances(t_run, both, ref_labels)
    out.figures["puppet_adopted_frames"] = pp.plot_regulation_frames(run["puppet"], runs, run["targets"], times,
                                                                     settings.record_every, ref_labels, render)
    out.figures["puppet_adopted_controls"] = pp.plot_puppet_controls(t_run, [r.traj.tau for r in runs], ref_labels)
    closest = int(np.argmin([r.distance_mm[-1] / r.distance_mm[0] for r in runs]))
    out.animation, _ = pp.animate_puppet(run["puppet"], runs[closest], run["targets"][closest], settings.record_every)
    out.markdown.append(pr.regulation_table(run["summary"]))
    shown = None
    if not budget and run["sweep"]:  # a long run's model: its own validation regulation, at the gain it chose
        val = results[adopted]["regulation"]
        chosen = run["sweep"][run["kd_full"]]
        if len(chosen["final_mm"]) != len(val["initial_mm"]):
            raise ValueError(f"the validation sweep of {source} has {len(chosen['final_mm'])} references, the "
                             f"budget run's scoring {len(val['initial_mm'])}: rerun the chapter's stored choices")
        shown = {"epoch": epoch, "kd_full": run["kd_full"], "initial_mm": val["initial_mm"],
                 "final_mm": chosen["final_mm"]}
    out.markdown.append(pr.validation_vs_test_text(adopted, results[adopted], run["summary"], shown))
    # its training (loss terms, parameter norms: no weight-decay collapse) and the checks of its learned input
    log, out.planned = adp.adopted_log(ad, epoch)
    out.figures["puppet_adopted_loss"] = plot_loss_curves(log)
    out.figures["puppet_adopted_parameter_norms"] = plot_parameter_norms(log)
    data = abl.data_for(ad)
    out.summary = pc.model_summary(model, data, log)
    out.markdown.append(pr.model_summary_text(out.summary, source.rsplit("/", 1)[-1][:-3], epoch, out.planned))
    checks, act, _ = pc.model_checks(run["puppet"], model, run["targets"], settings)
    checks["by_snapshot"] = (adp.stored_adopted_scan(ad, model, epoch, act["runs"], data, run["puppet"], settings)
                             if scale.snapshot_scan else [])
    if checks["by_snapshot"]:
        out.markdown.append(pr.snapshot_table(checks["by_snapshot"]))
    out.markdown.append(pr.model_checks_text(checks))
    out.checks = checks
    return out


def seed_choice_section(record: dict, settings: object, scale: object, baseline_summary: list[dict],
                        distances: dict[str, list[np.ndarray]], t_run: np.ndarray, ref_labels: list[str],
                        adopted: AdoptedSection) -> Section:
    """The set-up that the seed check of the adoption ranks first (``record["seed_check"]``, :func:`rolnn.systems.
    puppet.report.seed_check`: the lowest median validation ratio over its seeds) where that is not the
    ``adopted`` one: its model (its long run where one is committed, else its budget run) regulated on the test
    references like the adopted one (k chosen on the validation references from ``scale.gain_grid``), beside the
    baseline's and the adopted model's ``distances``. A comparison made after the results, not an adoption: the
    claims stay the adopted set-up's. Where the adoption holds (or nothing is checked): a sentence, no run."""
    check = record.get("seed_check") or {}
    best = check.get("lowest_median_over_seeds")
    if adopted.run is None or not best or check.get("adopted_is_lowest"):
        why = ("The adopted set-up also ranks first over its seeds, so there is no other set-up to compare."
               if best else "No seed runs, so no seed check to compare with.")
        return Section({"ablation": None, "why": why}, markdown=[why])
    ad = abl.ABLATIONS[best]
    model, epoch, source = adp.adopted_model(ad)
    run = adp.regulate_adopted(ad, model, settings, scale.gain_grid, baseline_summary)
    runs = [r["rolnn"] for r in run["result"].runs]
    test, ours = pr.summary_regulation(run["summary"]), pr.summary_regulation(adopted.run["summary"])
    ratios = abl.final_ratios(test)
    rec = {"ablation": best, "source": source, "epoch": epoch, "long_run_diverged": adp.long_run_divergence(ad),
           "median_ratio_over_seeds": check["by_setup"][best]["median_ratio_over_seeds"],
           "references": run["summary"], "gains": ex.gains_record(run["kd_full"], run["sweep"], *run["gains"]),
           "test_ratios": [None if np.isinf(r) else r for r in ratios], "median_test_ratio": _median_or_none(test),
           "n_reached": int(sum(r < PUPPET_REACHED_FRACTION for r in ratios)),
           "adopted_median_test_ratio": _median_or_none(ours)}
    out = Section(rec)
    both = {"RO-LNN, baseline": distances["rolnn"],
            f"RO-LNN, {adopted.name}": [r["rolnn"].distance_mm for r in adopted.run["result"].runs],
            f"RO-LNN, {best}": [r.distance_mm for r in runs], "replay_miscalibrated": distances["replay_miscalibrated"]}
    out.figures["puppet_seed_choice_distance"] = pp.plot_puppet_distances(t_run, both, ref_labels)
    edge = " (at the grid's edge)" if run["at_grid_edge"] else ""
    finals = ", ".join(f"{i:.1f} -> " + ("diverged" if f is None else f"{f:.1f}")
                       for i, f in zip(test["initial_mm"], test["final_mm"], strict=True))
    out.markdown.append(
        f"**The seed check's first, `{best}`, on the test references** (a comparison made after the results, not an "
        f"adoption: the claims below stay `{adopted.name}`'s). Model `{source}` (epoch {epoch}), gain scale "
        f"k = {run['kd_full']}{edge} chosen on the validation references: {finals} mm, final / initial "
        f"{', '.join(map(pr.ratio_text, ratios))} (median **{pr.ratio_text(rec['median_test_ratio'])}**; "
        f"{rec['n_reached']} of {len(ratios)} below {PUPPET_REACHED_FRACTION:.0%}), against "
        f"{pr.ratio_text(rec['adopted_median_test_ratio'])} for the adopted `{adopted.name}` (epoch {adopted.epoch}).")
    out.markdown.append(pr.regulation_table(run["summary"]))
    return out


def _median_or_none(regulation: dict) -> float | None:
    """The median final / initial of a ``regulation`` record (:func:`rolnn.systems.puppet.ablations.
    validation_ratio`), None where it is inf (JSON has no inf)."""
    m = abl.validation_ratio({"regulation": regulation})
    return None if m == float("inf") else m


def chapter_claims(summary: list[dict], model_checks: dict, model_summary: dict, epoch: int, planned: int,
                   adopted: AdoptedSection) -> tuple[list[Claim], list[Claim]]:
    """The chapter's claims (Sec. experiments:monkey: regulation of 3 unseen references, u -> 0) and diagnoses
    (the learned input's checks) for the baseline model and, where one is adopted, the adopted set-up; each with
    the note of its model's epoch."""
    note = training_note(epoch, planned)
    claims = with_note(puppet_regulation_claims(summary), note)
    diagnoses = with_note([puppet_diagnosis(model_checks, model_summary["latent_term_scales"])], note)
    if adopted.run is not None:
        ad_note = training_note(adopted.epoch, adopted.planned) or f" (model at epoch {adopted.epoch})"
        if adopted.diverged is not None:
            ad_note = (f" (model at epoch {adopted.epoch}, the last good checkpoint of a long run that diverged in "
                       f"training at epoch {adopted.diverged['epoch']} of {adopted.planned})")
        qualifier = f" [adopted set-up: {adopted.name}]"
        claims += with_note(puppet_regulation_claims(adopted.run["summary"], qualifier=qualifier), ad_note)
        diagnoses += with_note([puppet_diagnosis(adopted.checks, adopted.summary["latent_term_scales"], qualifier)],
                               ad_note)
    return claims, diagnoses


def adopted_record(adopted: AdoptedSection) -> dict | None:
    """The adopted set-up's part of ``results/puppet.json`` (None where none is adopted)."""
    if adopted.run is None:
        return None
    run = adopted.run
    return {"ablation": adopted.name, "source": adopted.source, "epoch": adopted.epoch,
            "epochs_planned": adopted.planned, "long_run_diverged": adopted.diverged, "references": run["summary"],
            "model": adopted.summary,
            "model_checks": adopted.checks, "gains": ex.gains_record(run["kd_full"], run["sweep"], *run["gains"])}


@dataclass
class Section:
    """A section's computed record, its figures (by the name they are saved under) and its Markdown, in order."""

    record: dict
    figures: dict[str, Figure] = field(default_factory=dict)
    markdown: list[str] = field(default_factory=list)


def gains_text(kp: np.ndarray, kd: np.ndarray, kd_full: float) -> str:
    """Markdown: the paper's latent gains (App. gains) beside the designed ones (the pullback of ``kd_full`` I)."""
    return ("| gains | latent Kp | latent Kd |\n|---|---|---|\n"
            f"| paper | {PUPPET_PAPER_KP} | {PUPPET_PAPER_KD} |\n"
            f"| designed, k = {kd_full} | {tuple(round(float(x), 3) for x in kp)} | "
            f"{tuple(round(float(x), 4) for x in kd)} |")


def model_checks_section(puppet: Puppet, model: object, targets: list, settings: object, run: str, snapshot: str,
                         epoch: int, data: object, scale: object) -> tuple[Section, dict]:
    """The checks of the learned input (:func:`rolnn.systems.puppet.checks.model_checks`: step responses of
    the wrist, open-loop prediction of the references' pulses) with their figures, and the same step-response check
    along the training run (each committed snapshot up to the model, stored with it) where ``scale.snapshot_scan``.
    Returns the section (its record: the checks) and the step responses (``act``)."""
    checks, act, pred = pc.model_checks(puppet, model, targets, settings)
    a = checks["actuation"]
    out = Section(checks)
    out.figures["puppet_actuation_check"] = pp.plot_actuation_check(act["cos"], act["ratio"], a["start_labels"],
                                                                    a["command_labels"], PUPPET_STEP_SECONDS,
                                                                    act["diverged"])
    out.figures["puppet_prediction_check"] = pp.plot_prediction_check(
        pred["t"], pred["error_curve_mm"], pred["motion_curve_mm"],
        [f"pulse of reference {i + 1}" for i in range(len(targets))], pred["diverged_at_s"])
    checks["by_snapshot"] = (ps.stored_run_scan(run, snapshot, epoch, model, act["runs"], data, puppet, settings)
                             if scale.snapshot_scan else [])
    if checks["by_snapshot"]:
        out.markdown.append(pr.snapshot_table(checks["by_snapshot"]))
    out.markdown.append(pr.model_checks_text(checks))
    return out, act


def ablations_section(root: object = None) -> tuple[Section, dict]:
    """The ablations' budget runs (:mod:`rolnn.systems.puppet.ablations`) as scored, with the adoption by the rule
    fixed in advance: the record (``results/puppet_ablations.json`` less its scale), the summary figure, the table,
    the status and the diagnosis claim, the exciting-commands verdict and the seed runs (``<root>/seeds``, outside
    the adoption); and the scored results by ablation."""
    root = root or abl.default_root()
    results = abl.gather(root)
    record = abl.record(results)
    failures = abl.training_failures(root)
    missing = [n for n in abl.ABLATIONS if n not in results and n not in failures]
    diagnosis = abl.predictive_diagnosis(results)
    seed_dir = abl.seed_root(root)
    seeds = pr.seed_rows(abl.gather(seed_dir), results, abl.training_failures(seed_dir))
    check = pr.seed_check(seeds, record.get("adopted"))
    out = Section({**record, "missing": missing, "training_diverged": failures, "diagnoses": [diagnosis.to_dict()],
                   "seeds": {name: {str(k): v for k, v in by_seed.items()} for name, by_seed in seeds.items()},
                   "seed_check": check})
    if results:
        out.figures["puppet_ablations"] = pp.plot_ablations(record, PUPPET_REACHED_FRACTION, PREDICTIVE_COS)
        out.markdown.append(pr.table(results))
    out.markdown += [pr.status_text(record, missing, failures), claims_table([diagnosis]),
                     pr.exciting_verdict(results, seeds, PREDICTIVE_COS),
                     pr.later_tests_verdict(results, PREDICTIVE_COS, failures), pr.seed_table(seeds),
                     pr.seed_check_text(check, PREDICTIVE_COS)]
    return out, results
