"""The puppet chapter's tables and text (Markdown) of the experiment's and the checks' numbers.
"""

from __future__ import annotations

from rolnn.plotting import controller_label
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
    return (
        f"Step responses ({a['n_scored']} commands that move the puppet): median cosine {a['median_cos']:.2f} on the "
        f"keypoints ({a['median_latent_cos']:.2f} in the latent space), {100 * a['fraction_cos_above_0.5']:.0f} % of "
        f"the cosines above 0.5, median length ratio {a['median_ratio']:.2f}; under u = 0 over the same "
        f"{a['seconds']:g} s the model drifts by {', '.join(f'{d:.1f}' for d in a['model_drift_mm'])} mm from its "
        f"start (the simulation: {', '.join(f'{d:.2f}' for d in a['true_drift_mm'])} mm). "
        f"Open-loop prediction after {last:g} s: error "
        f"{', '.join(f'{row[-1]:.0f}' for row in p['error_mm'])} mm against a motion of "
        f"{', '.join(f'{row[-1]:.0f}' for row in p['motion_mm'])} mm (per reference pulse; at the start the error "
        f"is the reconstruction of the initial pose, {p['initial_error_mm'][0]:.1f} mm).")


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
