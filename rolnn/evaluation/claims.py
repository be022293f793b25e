"""Claims of the paper as records: what is claimed, the numbers measured, the verdict and where they come from.

A chapter builds its :class:`Claim` records here (the thresholds that decide them live in the functions of this
module and of the systems' experiment modules, next to the measurement), writes them to its results JSON, and
``tools/make_claims.py`` only formats them into the claims page.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from statistics import median

from rolnn.evaluation.statistics import fmt_value


def verdict(ok: bool | None) -> str:
    """The status of a claim for a reader: "reproduced", "not reproduced" or, for None, "undecided"."""
    if ok is None:
        return "undecided"
    return "reproduced" if ok else "not reproduced"


@dataclass(frozen=True)
class Claim:
    """One claim of the paper as a chapter measured it: the ``claim`` (a sentence), whether it is ``reproduced``
    (None: undecided, e.g. a run still converging), the ``numbers`` behind the verdict (a sentence with the
    values), the ``source`` (the executed chapter that measured it) and, optionally, a ``status`` that qualifies
    the verdict (e.g. "reproduced on our definition")."""

    claim: str
    reproduced: bool | None
    numbers: str
    source: str = ""
    status: str | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.claim, str) and self.claim and isinstance(self.numbers, str)):
            raise ValueError("a Claim needs a claim sentence and the numbers behind it")
        if self.reproduced is not None and not isinstance(self.reproduced, bool):
            raise ValueError(f"Claim.reproduced must be True, False or None, got {self.reproduced!r}")

    @property
    def verdict(self) -> str:
        return self.status or verdict(self.reproduced)

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None or k == "reproduced"}

    @classmethod
    def from_dict(cls, d: dict) -> Claim:
        return cls(**{k: d[k] for k in ("claim", "reproduced", "numbers", "source", "status") if k in d})


def claims_table(claims: list[Claim]) -> str:
    """A markdown table (claim | status | numbers) of ``claims``."""
    rows = "\n".join(f"| {c.claim} | {c.verdict} | {c.numbers} |" for c in claims)
    return f"| claim | status | numbers |\n|---|---|---|\n{rows}"


def with_note(claims: list[Claim], note: str) -> list[Claim]:
    """``claims`` with ``note`` (e.g. " (model at epoch 1200 of 3000)") appended to each status; unchanged if empty."""
    if not note:
        return list(claims)
    return [Claim(c.claim, c.reproduced, c.numbers, c.source, c.verdict + note) for c in claims]


def training_note(epoch: int, planned: int) -> str:
    """The note of a claim measured on a model that has not finished its planned training ("" if it has)."""
    return "" if epoch >= planned else f" (model at epoch {epoch} of {planned})"


# ----------------------------------------------------------------------------- the chapters' claims and thresholds
MESH_PEAK_M = 0.05
"""Chapter 01: "approximately reducible to 3 DoFs" read as a median peak mesh displacement below 5 cm."""
RESIDUAL_TARGET_DEG = 5.0
"""Chapter 02: alpha -> pi/2 read as a median residual angle 90 deg - alpha below 5 deg."""
IDENTITY_TOL = 1e-10
"""Chapter 00b: the largest residual of an exact identity (float64) counted as zero."""
EUCLIDEAN_SHARE = 0.75
"""Chapter 02b: the learned fibres "stay Euclidean-orthogonal" where their residual is at least this share of the
exact Euclidean-orthogonal one."""
MOVE_DEG = 1.0
"""Chapter 02b: a training change "moves the fibres" where it lowers the median residual by at least this."""
PREDICTIVE_COS = 0.5
"""Chapter 06 (the ablations): the learned input counts as predictive where the median step-response cosine
exceeds this."""
PROJECTED_WITHIN = 2.0
"""Chapter 04: "similar" tracking errors of the original and the projected reference: within this factor."""


def reducibility_claim(pend: dict) -> Claim:
    """Chapter 01 (Sec. experiments:pendulum): the augmented pendulum is approximately reducible to 3 DoFs."""
    ok = pend["mesh_peak_m"]["median"] < MESH_PEAK_M
    flat = pend.get("variant") == "paper"  # block-diagonal h: the 3-D submanifold is flat, PCA reaches the floor
    return Claim(
        "the system is approximately reducible to 3 DoFs (the mesh moves little)", ok,
        f"median peak mesh {1e3 * pend['mesh_peak_m']['median']:.1f} mm vs pendulum "
        f"{pend['pend_peak_rad']['median']:.2f} rad; 3-D PCA RMSE {pend['pca_rmse']['3']:.4f} = "
        f"{pend['pca3_over_floor']:.2f}x the nonlinear floor "
        + ("(flat submanifold: a linear reduction suffices)" if flat else "(the coupling bends it)"),
        "executed/01_augmented_pendulum", "reproduced on our definition" if ok else None)


PAPER_EPOCHS = 2000
"""The pendulum training length the paper states (its Sec. V-A)."""


def residual_angle_claim(tr: dict) -> Claim:
    """Chapter 02 (eq. riemannian_angle_between_image_and_nullspace): alpha -> pi/2 after training."""
    res = tr["residual_angle_deg"]
    first, last = res[min(res, key=int)], res[max(res, key=int)]
    ok = last["median_deg"] < RESIDUAL_TARGET_DEG
    status = None if ok else ("not reproduced: the residual shrinks but stays far from 0"
                              if last["median_deg"] < 0.5 * first["median_deg"] else None)
    numbers = (f"median residual {first['median_deg']:.1f} deg at epoch {min(res, key=int)} -> "
               f"{last['median_deg']:.2f} deg at epoch {max(res, key=int)}")
    at_paper = res.get(str(PAPER_EPOCHS))
    if at_paper is not None and max(res, key=int) != str(PAPER_EPOCHS):
        numbers += f"; {at_paper['median_deg']:.2f} deg at the paper's {PAPER_EPOCHS} epochs"
        if ok and at_paper["median_deg"] >= RESIDUAL_TARGET_DEG:
            status = f"reproduced at epoch {max(res, key=int)}, not at the paper's {PAPER_EPOCHS} epochs"
    claim = Claim("alpha -> pi/2 after training (median residual angle 90 deg - alpha below "
                  f"{RESIDUAL_TARGET_DEG:g} deg)", ok, numbers, "executed/02_learning", status)
    note = training_note(tr["epochs_reached"], tr["epochs_planned"]).replace("model at", "training at")
    return with_note([claim], note)[0]


def identities_claim(ids: dict) -> Claim:
    """Chapter 00b (App. latent_convergence_bounds): the AE is a projection and Delta_perp = 0 when M-orthogonal."""
    worst = max(v for k, v in ids["max_residuals"].items() if "finite differences" not in k)
    return Claim("the AE is a projection and Delta_perp = 0 for an M-orthogonal reduction "
                 "(App. latent_convergence_bounds)", worst < IDENTITY_TOL,
                 f"largest residual {worst:.1e} over {ids['n_samples']} states", "executed/00b_identities")


def pullback_claim(geo: dict) -> Claim:
    """Chapter 00: the pullback identities hold exactly in SymPy."""
    n = sum("exactly_zero" in v for v in geo["checks"].values())
    ok = bool(geo["all_identities_exact"])
    return Claim("the pullback identities (eqs. pullback_coriolis, app_simplification_d2_rho, "
                 "lyapunov_derivative_simple)", ok, f"{n} identities simplify to 0 in SymPy",
                 "executed/00_pullback_geometry", "reproduced (exact)" if ok else None)


def iss_claim(iss: dict) -> Claim:
    """Chapter 05 (Thm. latentISS): the latent error stays in the ISS tube, measured (beyond the paper)."""
    numbers = (f"{iss['n_diverged']} of {iss['n_runs']} runs diverged; median max ‖x‖ / bound "
               f"{iss['median_tightness']:.1e}" if iss["median_tightness"] is not None else "no computable run")
    return Claim("Thm. latentISS: the latent error stays in the ISS tube (measured, beyond the paper)",
                 iss["n_held"] == iss["n_computable"] and iss["n_computable"] > 0, numbers, "executed/05_iss",
                 f"held on {iss['n_held']} of {iss['n_computable']} runs with computable constants")


def _reader(name: str) -> str:
    """A controller's name as the book writes it (``rolnn.plotting.CONTROLLER_STYLE``: "linear-intrusive", not
    ``linear_intrusive``)."""
    from rolnn.plotting import controller_label

    return controller_label(name)


def regulation_claims(med: dict[str, float], settle: dict[str, float], fmt: object) -> list[Claim]:
    """Chapter 03 (Fig. bd_pend:regulation_errors_median_over_time): per controller its median final error
    ``med`` and median settling time ``settle``; ``fmt(name, x, unit="")`` prints a value ("diverged (k of n)")."""
    src = "executed/03_regulation"
    out = [Claim(f"RO-LNN ({label}) converges more accurately than PD (median final error)",
                 bool(med[name] < med["pd"]), f"{fmt(name, med[name])} vs PD {fmt('pd', med['pd'])}", src)
           for name, label in (("rolnn", "paper gains"), ("rolnn_designed", "designed gains"))]
    out.append(Claim("linear-intrusive below PD (median final error)", bool(med["linear_intrusive"] < med["pd"]),
                     f"{fmt('linear_intrusive', med['linear_intrusive'])} vs PD {fmt('pd', med['pd'])}", src))
    li = settle["linear_intrusive"]
    out.append(Claim("linear-intrusive converges fastest (median time to 10 % of the initial error)",
                     bool(math.isfinite(li) and li <= min(settle.values())),
                     ", ".join(f"{_reader(k)} {fmt(k, v, ' s')}" for k, v in settle.items()), src))
    return out


def holding_force_diagnosis(h: dict) -> Claim:
    """Chapter 03, ours: how well the lifted RO-LNN holding force d rho^T g matches g at the set points."""
    return Claim(
        "diagnosis (ours): the lifted RO-LNN holding force d rho^T g at the regulation set points", None,
        f"median error {100 * h['median']:.0f} % of ‖g‖ (learned), {100 * h['nominal_median']:.0f} % with the true "
        f"system pulled back through the learned embedding, {100 * h.get('floor_median', float('nan')):.0f} % "
        f"floor of any lift d rho^T tau ({100 * h.get('ideal_chart_floor_median', float('nan')):.0f} % for the "
        "ideal chart)", "executed/03_regulation", "measured")


def tracking_claims(avg: dict[str, float], projected: float, n_div_projected: int, trials: int,
                    fmt: object) -> list[Claim]:
    """Chapter 04 (Figs. bd_pend:tracking_errors_median_over_time and following): per controller its median
    time-averaged error ``avg``, and that of the RO-LNN on the projected reference (``projected``)."""
    src = "executed/04_tracking"
    out = [Claim(f"RO-LNN ({label}) tracks better than PD (median time-averaged error)", bool(avg[name] < avg["pd"]),
                 f"{fmt(name, avg[name])} vs PD {fmt('pd', avg['pd'])}", src)
           for name, label in (("rolnn", "paper gains"), ("rolnn_designed", "designed gains"))]
    out.append(Claim("the hybrid controller has the lowest tracking error", bool(avg["hybrid"] <= min(avg.values())),
                     ", ".join(f"{_reader(k)} {fmt(k, v)}" for k, v in avg.items()), src))
    w = PROJECTED_WITHIN
    ok = bool(math.isfinite(avg["rolnn"]) and 1 / w <= projected / avg["rolnn"] <= w)
    out.append(Claim(f"errors are similar for the original and the projected reference (within {w:g}x)", ok,
                     f"{fmt_value(projected, n_div_projected, trials)} vs {fmt('rolnn', avg['rolnn'])}", src))
    return out


def tracking_diagnosis(trk: dict) -> Claim:
    """Chapter 04, ours: the tracking references against the training data (sampling, latent box, feedforward)."""
    cov, s = trk["coverage"], trk.get("reference_sampling")
    text = ""
    if s is not None:
        text = (f"{s['rejected']} of {s['rejected'] + len(cov)} circles drawn were drawn again "
                f"({s.get('rejected_joint_range', '?')} outside the training data's joint range, "
                f"{s.get('rejected_latent_box', '?')} outside the latent box); {100 * s['inside_latent_box']:.0f} % of "
                "the reference states inside the training latent box (goal 95 %); ")
    ff = [c["feedforward_error"] for c in cov]
    text += (f"{sum(c['fraction_outside'] > 0.5 for c in cov)} of {len(cov)} circles lie mostly outside the training "
             f"latent box; lifted feedforward error, median over circles: "
             f"{100 * median(f['median_relative'] for f in ff):.0f} % (learned), "
             f"{100 * median(f['nominal_median_relative'] for f in ff):.0f} % (nominal), "
             f"{100 * median(f.get('floor_median_relative', float('nan')) for f in ff):.0f} % (floor of any lift)")
    return Claim("diagnosis (ours): the tracking references against the training data", None, text,
                 "executed/04_tracking", "measured")


SCALE_LABELS = {"input_per_unit": "input per rad/s (largest singular value of dphi^T B_theta)"}
"""Readable names of :func:`rolnn.evaluation.latent_term_scales`' keys where the key is a code name."""


def prediction_text(p: dict, row: int = -1, unit: str = "") -> str:
    """The errors [mm] of a prediction record (:func:`rolnn.systems.puppet.checks.prediction_record`) at horizon
    index ``row``, one per command, each followed by ``unit`` (e.g. " mm"): "diverged at t s" where its rollout
    diverged before that horizon."""
    at = p.get("diverged_at_s") or [None] * len(p["error_mm"])
    return ", ".join(f"{e[row]:.0f}{unit}" if e[row] is not None else f"diverged at {d:.2f} s"
                     for e, d in zip(p["error_mm"], at, strict=True))


def puppet_diagnosis(checks: dict, scales: dict | None, qualifier: str = "") -> Claim:
    """Chapter 06, ours: the learned actuation against the simulated wrist (step responses, open-loop prediction).
    ``qualifier`` (e.g. " [adopted set-up: native_100hz]") ends the claim's sentence."""
    a, p = checks["actuation"], checks["prediction"]
    text = (f"step responses ({a['seconds']:g} s, {a['n_scored']} commands from {len(a['start_labels'])} rest "
            f"states): median cosine (predicted, true effect on the keypoints) {a['median_cos']:.2f}, "
            f"{100 * a['fraction_cos_above_0.5']:.0f} % above 0.5; open-loop prediction of the reference pulses "
            f"after {p['horizons_s'][-1]:g} s: error {prediction_text(p, unit=' mm')} vs "
            f"motion {', '.join(f'{m[-1]:.0f}' for m in p['motion_mm'])} mm")
    if scales:
        text += "; median learned latent forces over the data: " + ", ".join(
            f"{SCALE_LABELS.get(k, k)} {v:.1e}" for k, v in scales.items())
    return Claim(f"diagnosis (ours): the learned actuation against the simulated wrist{qualifier}", None, text,
                 "executed/06_puppet", "measured")


PUPPET_REACHED_FRACTION = 0.2
"""Chapter 06: the regulation claim, a final mean keypoint distance below this fraction of the initial one."""
PUPPET_U_AT_TARGET = 0.05
"""Chapter 06: the convergence claim, a final |u| below this [rad/s] (the command vanishes at a rest state)."""


def puppet_regulation_claims(summary: list[dict], source: str = "executed/06_puppet", qualifier: str = ""
                             ) -> list[Claim]:
    """The paper's puppet claims on the regulation summary (:func:`regulation_summary`): the lift reaches every
    reference (final distance below :data:`PUPPET_REACHED_FRACTION` of the initial), the command vanishes there
    (final |u| below :data:`PUPPET_U_AT_TARGET` on a reference it reached: a small command short of the reference
    is a stall, and counts against the claim), and (ours) it beats the open-loop replay through the
    miscalibrated wrist. ``qualifier`` (e.g. " [adopted set-up: bar_observed]") ends each claim's sentence."""
    ro = [e["controllers"]["rolnn"] for e in summary]
    mis = [e["controllers"]["replay_miscalibrated"] for e in summary]

    def fin(c: dict) -> str:
        return "diverged" if c["diverged"] else f"{c['final_mm']:.1f}"

    reached = [not c["diverged"] and c["final_mm"] <= PUPPET_REACHED_FRACTION * c["initial_mm"] for c in ro]
    # at the target: a small final command away from the reference (e.g. a lift that does next to nothing) is a
    # stall, not the paper's convergence; such a reference counts against the claim and says so
    converged = [r and c["final_abs_u"] < PUPPET_U_AT_TARGET for r, c in zip(reached, ro, strict=True)]

    def u_at(c: dict, r: bool, ok: bool) -> str:
        if c["diverged"]:
            return "diverged"
        if not r:
            return f"{c['final_abs_u']:.3f} (not at the target: {c['final_mm']:.1f} mm away)"
        return f"{c['final_abs_u']:.3f}" + ("" if ok else " (at the target, too large)")

    better = [not c["diverged"] and (m["diverged"] or c["final_mm"] < m["final_mm"])
              for c, m in zip(ro, mis, strict=True)]
    pct = round(100 * PUPPET_REACHED_FRACTION)
    q = qualifier
    return [
        Claim(f"the RO-LNN underactuated lift regulates the (simulated) puppet to {len(ro)} unseen references "
              f"(final distance below {pct} % of the initial){q}", bool(all(reached)),
              "; ".join(f"{c['initial_mm']:.0f} -> {fin(c)} mm" + (" (reached)" if r else "")
                        for c, r in zip(ro, reached, strict=True)), source),
        Claim(f"the command u converges to 0 at the target (final ‖u‖ < {PUPPET_U_AT_TARGET} rad/s){q}",
              bool(all(converged)),
              "; ".join(u_at(c, r, ok) for c, r, ok in zip(ro, reached, converged, strict=True)), source),
        Claim(f"closed loop beats the open-loop replay through a 10 % miscalibrated wrist (ours, not the paper's){q}",
              bool(all(better)), "; ".join(f"{fin(c)} vs {fin(m)} mm" for c, m in zip(ro, mis, strict=True)), source),
    ]


# ----------------------------------------------------------------------------- the verdict: the paper's own claims
PAPER_CLAIMS: tuple[tuple[str, str, str], ...] = (
    ("augmented_pendulum", "the system is approximately reducible",
     "The 15-DoF augmented pendulum is approximately reducible to its 3 pendulum DoFs."),
    ("pullback_geometry", "the pullback identities",
     "The pullback dynamics satisfy the paper's identities (eqs. (29), (31) and (38))."),
    ("identities", "the AE is a projection",
     "The AE is a projection, and the alignment disturbance vanishes for an M-orthogonal one."),
    ("training", "alpha -> pi/2", "Training drives the Riemannian angle alpha towards pi/2."),
    ("iss", "Thm. latentISS", "The latent closed loop is locally exponentially ISS (proved; measured here)."),
    ("regulation", "RO-LNN (paper gains) converges more accurately",
     "The RO-LNN controller regulates more accurately than the model-free PD."),
    ("tracking", "RO-LNN (paper gains) tracks better", "The RO-LNN controller tracks better than the PD."),
    ("tracking", "the hybrid controller has the lowest", "The hybrid RO-LNN law has the lowest tracking error."),
    ("tracking", "errors are similar for the original and the projected",
     "Tracking the projected reference gives similar errors."),
    ("puppet", "the RO-LNN underactuated lift regulates",
     "The underactuated RO-LNN law regulates the puppet to 3 unseen references."),
    ("puppet", "the command u converges to 0", "The command converges to zero when the target is reached."),
)
"""The paper's own claims, in the order of the paper: (results file, the start of the chapter's Claim sentence,
the paper's statement in short). The verdict box and the first table of the claims page list these; every other
Claim record is a finding of ours."""


def paper_claim_rows(results: dict[str, list[dict]]) -> tuple[list[dict], list[tuple[str, dict]]]:
    """Split the Claim records of each results file (name -> its ``claims`` + ``diagnoses`` dicts) into the rows of
    :data:`PAPER_CLAIMS` (each with ``statement``; a claim measured on two set-ups, as the puppet's, gives two rows;
    a paper claim no chapter has measured yet gives a row with ``claim`` None) and the remaining findings
    (results name, record), in their order."""
    used: set[tuple[str, int]] = set()
    rows = []
    for name, start, statement in PAPER_CLAIMS:
        hits = [(i, c) for i, c in enumerate(results.get(name, [])) if c["claim"].startswith(start)]
        used |= {(name, i) for i, _ in hits}
        rows += [{"results": name, "statement": statement + _setup(c["claim"]), **c} for _, c in hits] or [
            {"results": name, "statement": statement, "claim": None}]
    findings = [(name, c) for name, recs in results.items() for i, c in enumerate(recs) if (name, i) not in used]
    return rows, findings


def _setup(claim: str) -> str:
    """The set-up a claim sentence names at its end (" [adopted set-up: ...]"), or ""."""
    return f" {claim[claim.rindex('['):]}" if claim.endswith("]") and "[" in claim else ""


def status_badge(record: dict) -> str:
    """A claim's status as a coloured sphinx-design badge: green reproduced, red not reproduced, grey otherwise
    (undecided, a measurement, or not measured)."""
    if record.get("claim") is None:
        return "{bdg-secondary}`not measured`"
    ok = record.get("reproduced")
    short = {True: "reproduced", False: "not reproduced"}.get(ok, "undecided")
    kind = {True: "success", False: "danger"}.get(ok, "secondary")
    note = Claim.from_dict(record).verdict
    # the badge stays short (it does not wrap); the qualifier follows as text
    if note.startswith(short):  # "reproduced at epoch 3000, ...": the badge says the first word
        note = note[len(short):].lstrip(" :,;")
    return f"{{bdg-{kind}}}`{short}`" + (f" {note}" if note and note != short else "")


def chapter_verdict(claims: list[Claim | dict], diagnoses: list[Claim | dict] = ()) -> str:
    """The verdict a chapter opens with (MyST, glued to the top of its page from the cell that computes its
    claims): one line per claim with its coloured status (:func:`status_badge`) and numbers, then how many of the
    chapter's own findings (``diagnoses``) hold; the full tables stay where they are computed."""
    recs = [c.to_dict() if isinstance(c, Claim) else dict(c) for c in claims]
    lines = [f"- {status_badge(r)}: {r['claim']} ({r['numbers']})" for r in recs]
    if not lines:
        lines = ["- This chapter makes no claim of the paper's; it measures what the others rely on."]
    diag = [c.to_dict() if isinstance(c, Claim) else dict(c) for c in diagnoses]
    if diag:
        held = sum(d.get("reproduced") is True for d in diag)
        lines.append(f"- Our findings in this chapter: {held} of {len(diag)} hold (the table at the end); every "
                     "claim of the book on the [verdict page](../claims.md).")
    return "\n".join(lines)
