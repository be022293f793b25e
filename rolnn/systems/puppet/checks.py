"""The checks of the puppet's learned model (issue: the puppet's input map): the step responses of the wrist and
the learned input's agreement with them, the open-loop prediction of validation pulses, the data and model summaries,
and the snapshot scans of these checks over a run.
"""

from __future__ import annotations

import numpy as np
import torch

from rolnn.core.checkpoints import available_snapshots, snapshot_epoch
from rolnn.core.model import ROLNN, load_pretrained
from rolnn.evaluation import displacement_agreement, latent_term_scales, open_loop_prediction
from rolnn.systems.puppet.bar import bar_inputs, uses_bar_input
from rolnn.systems.puppet.config import (
    PUPPET_PREDICTION_HORIZONS,
    PUPPET_STEP_AMPLITUDE,
    PUPPET_STEP_SECONDS,
    PuppetRegulationSettings,
)
from rolnn.systems.puppet.data import PuppetDataset
from rolnn.systems.puppet.experiments import PuppetTarget, _n_body, mean_keypoint_distance
from rolnn.systems.puppet.scene import Puppet

STEP_LABELS = ("+x", "-x", "+y", "-y", "+z", "-z")


def step_commands(amplitude: float = PUPPET_STEP_AMPLITUDE) -> np.ndarray:
    """The 6 constant step commands +-a e_i (bar frame) [rad/s], (6, 3), in the order of STEP_LABELS."""
    if not (np.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude must be > 0 rad/s, got {amplitude}")
    return np.stack([s * amplitude * e for e in np.eye(3) for s in (1.0, -1.0)])


def step_response_runs(puppet: Puppet, starts: list[tuple[np.ndarray, np.ndarray]],
                       amplitude: float = PUPPET_STEP_AMPLITUDE, seconds: float = PUPPET_STEP_SECONDS
                       ) -> dict[str, np.ndarray]:
    """Simulate, from each start (qpos, qvel), u = 0 and each of the 6 step commands (:func:`step_commands`)
    held for ``seconds``, sampled every physics step up to t = ``seconds`` included. Returns q, qd (S, 7, K, n),
    u (S, 7, K, 3) (index 0: u = 0, then the commands in the order of STEP_LABELS) and the commands (6, 3)."""
    if not starts:
        raise ValueError("give at least one start state (qpos, qvel)")
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be > 0, got {seconds}")
    cmds = step_commands(amplitude)
    dt = puppet.params.timestep
    out: dict[str, list] = {"q": [], "qd": [], "u": []}
    for start in starts:
        runs = [puppet.simulate(lambda t, q, qd, c=c: c, seconds + dt, record_every=1, initial=start)
                for c in np.vstack([np.zeros(3), cmds])]
        for key, attr in (("q", "q"), ("qd", "qd"), ("u", "tau")):
            out[key].append(np.stack([getattr(r, attr) for r in runs]))
    q = np.stack(out["q"])
    return {"q": q, "qd": np.stack(out["qd"]), "u": np.stack(out["u"]), "commands": cmds,
            "dt": dt, "seconds": seconds, "n_body": _n_body(puppet, q.shape[-1])}


def actuation_agreement(model: ROLNN, runs: dict[str, np.ndarray], min_effect_mm: float = 0.01,
                        theta0: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The RO-LNN's response to each step command against the simulation (runs from :func:`step_response_runs`):
    the *input effect* at the end, the run under the command minus the run under u = 0 from the same start (which
    removes the drift of either, e.g. a rest state that is no equilibrium of the learned model), compared with
    :func:`rolnn.evaluation.displacement_agreement` in keypoint space (phi of the latent rollout against q; scale
    free) and in the latent space (the rollout against rho(q)). Returns cos, ratio, latent_cos, latent_ratio
    (starts, 6), the true input effect [mm] (starts, 6) and the model's drift under u = 0 against the true one
    [mm] (starts,). Where the true effect is below ``min_effect_mm`` (a command that does not move the puppet,
    e.g. a yaw of the bar while only the string on its axis is taut) the direction is undefined: NaN. Everything
    is scored on the puppet's body (the first ``runs["n_body"]`` coordinates; the bar points, where observed, are
    left out: they move with the command whatever the model knows of the strings). A bar-angle model
    (:mod:`rolnn.systems.puppet.bar`) takes the integrals of the commands from the bar angles ``theta0`` (starts, 3)
    at each start (default 0).

    A rollout that diverges (the command's or the u = 0 run's from that start) counts as infinitely bad, the book's
    rule for diverged runs: that cell's cosines are -1 (the worst on the scale: it ranks below every finite
    prediction in the median and the fraction above 0.5), its ratios inf, and it is marked in ``diverged``
    (starts, 6); a start whose u = 0 run diverged has an inf model drift."""
    s, c, k, n = runs["q"].shape
    nb = int(runs.get("n_body", n))
    u = runs["u"]
    if uses_bar_input(model):
        u = bar_inputs(u, runs["dt"], None if theta0 is None else np.asarray(theta0, dtype=float)[:, None, :])
    pred = open_loop_prediction(model, runs["q"].reshape(s * c, k, n), runs["qd"].reshape(s * c, k, n),
                                u.reshape(s * c, k, -1), runs["dt"], diverged="record")
    lost = (pred["diverged_step"] >= 0).reshape(s, c)
    lost = lost[:, 1:] | lost[:, :1]  # (starts, 6): the command's run or the u = 0 run from its start
    q_pred = pred["q_pred"][:, -1].reshape(s, c, n)[..., :nb]
    z_pred, z_true = pred["z_pred"][:, -1].reshape(s, c, -1), pred["z_true"][:, -1].reshape(s, c, -1)
    q_true = runs["q"][:, :, -1, :nb]
    flat = lambda x: x.reshape(s * (c - 1), -1)  # noqa: E731
    with np.errstate(invalid="ignore"):  # inf - inf in a diverged cell, overwritten below
        kp = displacement_agreement(flat(q_true[:, 1:] - q_true[:, :1]), flat(q_pred[:, 1:] - q_pred[:, :1]))
        lat = displacement_agreement(flat(z_true[:, 1:] - z_true[:, :1]), flat(z_pred[:, 1:] - z_pred[:, :1]))
    shape = (s, c - 1)
    effect = mean_keypoint_distance(q_true[:, 1:], q_true[:, :1])
    moved = (effect >= min_effect_mm).ravel()
    for d in (kp, lat):
        d["cos"] = np.where(lost.ravel(), -1.0, d["cos"])
        d["ratio"] = np.where(lost.ravel(), np.inf, d["ratio"])
        for key in d:
            d[key] = np.where(moved, d[key], np.nan)
    q0_pred = pred["q_pred"][:, 0].reshape(s, c, n)[:, 0, :nb]
    with np.errstate(invalid="ignore"):
        drift = mean_keypoint_distance(q_pred[:, 0], q0_pred)
    return {"cos": kp["cos"].reshape(shape), "ratio": kp["ratio"].reshape(shape),
            "latent_cos": lat["cos"].reshape(shape), "latent_ratio": lat["ratio"].reshape(shape),
            "effect_mm": effect, "diverged": lost & moved.reshape(shape),
            "model_drift_mm": np.where(lost[:, 0] | ~np.isfinite(drift), np.inf, drift),
            "true_drift_mm": mean_keypoint_distance(q_true[:, 0], runs["q"][:, 0, 0, :nb])}


def actuation_check(puppet: Puppet, model: ROLNN, starts: list[tuple[np.ndarray, np.ndarray]],
                    amplitude: float = PUPPET_STEP_AMPLITUDE, seconds: float = PUPPET_STEP_SECONDS
                    ) -> dict[str, np.ndarray]:
    """Does the learned model know what the wrist does? :func:`step_response_runs` then
    :func:`actuation_agreement`. The underactuated lift relies on this input-to-state map: a cosine near 0 or
    below means the model expects a command to move the puppet in an unrelated or the opposite direction. The
    simulated step runs are returned under ``runs`` (to score other models on the same runs)."""
    runs = step_response_runs(puppet, starts, amplitude, seconds)
    return {**actuation_agreement(model, runs), "commands": runs["commands"], "runs": runs}


def actuation_summary(check: dict[str, np.ndarray]) -> dict[str, float | int]:
    """Summary of :func:`actuation_agreement` over the commands that move the puppet (the scored cells): their
    number and how many of them diverged (cosine -1), the median keypoint and latent cosines, the fraction of
    keypoint cosines above 0.5 and the median length ratio."""
    ok = ~np.isnan(check["cos"])
    if not ok.any():
        raise ValueError("no step command moved the puppet: nothing to score")
    lost = np.asarray(check.get("diverged", np.zeros_like(ok)), dtype=bool)
    return {"n_scored": int(ok.sum()), "n_diverged": int((lost & ok).sum()),
            "median_cos": float(np.median(check["cos"][ok])),
            "fraction_cos_above_0.5": float(np.mean(check["cos"][ok] > 0.5)),
            "median_latent_cos": float(np.nanmedian(check["latent_cos"][ok])),
            "median_ratio": float(np.median(check["ratio"][ok]))}


def prediction_check(puppet: Puppet, model: ROLNN, commands: list[object], duration: float,
                     horizons: tuple[float, ...] = PUPPET_PREDICTION_HORIZONS) -> dict[str, np.ndarray]:
    """Open-loop prediction of new commands (e.g. the pulses that made the references) from the initial pose:
    the mean keypoint distance [mm] between the decoded RO-LNN rollout and the simulation, and how far the
    simulated puppet has moved from its start, at each horizon <= ``duration`` (commands (C,), arrays (C, H)),
    and both as curves every 10 ms (``t`` (T,), ``*_curve_mm`` (C, T)). An error below the motion means the
    model predicts part of the response. A rollout that diverges is kept as diverged (its error is inf from the
    step it diverges, ``diverged_at_s`` (C,) the time of that step, NaN where it did not; see
    :func:`rolnn.evaluation.open_loop_prediction`)."""
    dt = puppet.params.timestep
    horizons = tuple(h for h in horizons if h <= duration + 1e-12)
    if not commands or not horizons:
        raise ValueError("give at least one command and one horizon <= duration")
    runs = [puppet.simulate(c, duration + dt, record_every=1) for c in commands]  # samples up to t = duration
    q, qd, u = (np.stack([getattr(r, k) for r in runs]) for k in ("q", "qd", "tau"))
    pred = open_loop_prediction(model, q, qd, bar_inputs(u, dt) if uses_bar_input(model) else u, dt,
                                diverged="record")
    idx = [min(q.shape[1] - 1, int(round(h / dt))) for h in horizons]
    nb = _n_body(puppet)
    err = mean_keypoint_distance(pred["q_pred"][..., :nb], q[..., :nb])
    motion = mean_keypoint_distance(q[..., :nb], q[:, :1, :nb])
    every = max(1, int(round(0.01 / dt)))
    return {"horizons_s": np.asarray(horizons), "error_mm": err[:, idx], "motion_mm": motion[:, idx],
            "initial_error_mm": err[:, 0], "t": runs[0].t[::every], "error_curve_mm": err[:, ::every],
            "motion_curve_mm": motion[:, ::every],
            "diverged_at_s": np.where(pred["diverged_step"] >= 0, pred["diverged_step"] * dt, np.nan)}


# ----------------------------------------------------------------------------- the chapter's procedure (06_puppet)
def data_summary(puppet: Puppet, data: PuppetDataset) -> dict:
    """The command runs of the data chapter: the largest mean keypoint distance from the start [mm] (and the run
    and sample where it occurs), the PCA components for 99 % of the motion's variance, and the error [mm] of the
    4 Hz recording interpolated to the training rate against the 100 Hz simulation (mean, 99th percentile, max)."""
    q_native = data.q_native.astype(float)
    n_runs, k = q_native.shape[:2]
    dist = mean_keypoint_distance(q_native, q_native[:1, :1])  # (runs, T) from the common settled start
    r_far, k_far = np.unravel_index(np.argmax(dist), dist.shape)
    t_fine = data.t_native[data.t_native <= data.t_rec[-1]]
    q_int, _, _ = data.interpolate(t_fine)
    diff = (q_int - q_native[:, : t_fine.size]).reshape(n_runs, t_fine.size, -1, 3)
    interp_err = 1e3 * np.linalg.norm(diff, axis=3)
    flat = q_native.reshape(-1, puppet.n)
    sv = np.linalg.svd(flat - flat.mean(axis=0), compute_uv=False)
    explained = np.cumsum(sv**2) / np.sum(sv**2)
    return {"n_runs": int(n_runs), "simulation_seconds": data.meta["simulation_seconds"],
            "max_mean_keypoint_distance_mm": float(dist.max()),
            "pca_components_99": int(np.searchsorted(explained, 0.99) + 1),
            "interpolation_error_mm": {"mean": float(interp_err.mean()), "p99": float(np.percentile(interp_err, 99)),
                                       "max": float(interp_err.max())},
            "nq": int(puppet.mj_model.nq), "nv": int(puppet.mj_model.nv), "n_observed": puppet.n,
            "farthest": {"run": int(r_far), "sample": int(k_far), "combo": [int(x) for x in data.combos[r_far]]}}


def model_summary(model: ROLNN, data: PuppetDataset, log: list[dict]) -> dict:
    """The trained model over the data: training hours (the log up to the model's epoch), its final loss terms,
    the median learned latent forces over the recorded data (every 4th sample), and the reconstruction [mm] of the
    100 Hz simulation (every 10th sample; mean and 95th percentile) against the motion from the initial pose."""
    q_native = data.q_native.astype(float)
    n = q_native.shape[-1]
    scales = latent_term_scales(model, data.q_rec[:, ::4], data.qd_rec[:, ::4])
    qs = torch.tensor(q_native[:, ::10].reshape(-1, n))
    qds = torch.tensor(data.qd_native[:, ::10].reshape(-1, n).astype(float))
    with torch.no_grad():
        q_rec, _ = model.project(qs, qds)
    rec_mm = mean_keypoint_distance(q_rec.numpy(), qs.numpy())
    motion_mm = mean_keypoint_distance(q_native[:, ::10], q_native[:, :1]).ravel()
    final = log[-1]
    return {"training_hours": sum(e["seconds"] for e in log) / 3600,
            "final_loss": {k: final[k] for k in ("total", "ae", "lnn_latent", "lnn_full", "weight_decay")},
            "reconstruction_mm": {"mean": float(rec_mm.mean()), "p95": float(np.percentile(rec_mm, 95))},
            "motion_mm_mean": float(motion_mm.mean()), "latent_term_scales": scales}


def _nan_to_none(a: np.ndarray) -> list[list[float | None]]:
    """Rows of floats for JSON, None where a value is NaN (not scored) or inf (diverged: see ``diverged``)."""
    return [[float(v) if np.isfinite(v) else None for v in row] for row in np.asarray(a, dtype=float)]


def prediction_record(pred: dict[str, np.ndarray]) -> dict[str, list]:
    """The JSON record of :func:`prediction_check`: horizons, error and motion [mm] per command and horizon, with
    None for an error after the command's rollout diverged (as a diverged regulation run's final distance is None),
    and ``diverged_at_s`` per command (None: did not diverge)."""
    return {"horizons_s": np.asarray(pred["horizons_s"]).tolist(), "error_mm": _nan_to_none(pred["error_mm"]),
            "motion_mm": np.asarray(pred["motion_mm"]).tolist(),
            "diverged_at_s": [None if np.isnan(v) else float(v) for v in pred["diverged_at_s"]]}


def model_checks(puppet: Puppet, model: ROLNN, targets: list[PuppetTarget], settings: PuppetRegulationSettings
                 ) -> tuple[dict, dict, dict]:
    """The checks of the learned input model from the initial pose and each reference's rest state: the step
    responses (:func:`actuation_check`) and the open-loop prediction of the references' pulses
    (:func:`prediction_check`, up to the longest horizon within ``settle``). Returns the JSON record, the
    actuation check (with its simulated ``runs``, for :func:`snapshot_scan`) and the prediction check."""
    starts = [puppet.initial_state()] + [(x.qpos, x.qvel) for x in targets]
    start_labels = ["initial pose"] + [f"reference {i + 1}" for i in range(len(targets))]
    act = actuation_check(puppet, model, starts)
    seconds = min(settings.settle, max(PUPPET_PREDICTION_HORIZONS))
    pred = prediction_check(puppet, model, [x.command for x in targets], seconds)
    record = {
        "actuation": {"amplitude": PUPPET_STEP_AMPLITUDE, "seconds": PUPPET_STEP_SECONDS,
                      "start_labels": start_labels, "command_labels": list(STEP_LABELS),
                      "cos": _nan_to_none(act["cos"]), "ratio": _nan_to_none(act["ratio"]),
                      "latent_cos": _nan_to_none(act["latent_cos"]), "effect_mm": act["effect_mm"].tolist(),
                      "diverged": act["diverged"].tolist(),
                      "model_drift_mm": _nan_to_none(act["model_drift_mm"][None])[0],
                      "true_drift_mm": act["true_drift_mm"].tolist(),
                      **actuation_summary(act)},
        "prediction": {"seconds": seconds, **prediction_record(pred),
                       "initial_error_mm": pred["initial_error_mm"].tolist()},
    }
    return record, act, pred


def snapshot_scan(run: str, snapshot: str, epoch: int, model: ROLNN, step_runs: dict, data: PuppetDataset,
                  snapshots: list[str] | None = None) -> list[dict]:
    """The step-response check along a training run: for each committed snapshot of ``run`` up to the chosen
    ``snapshot`` (at ``epoch``; ``snapshots``: a subset, default all), the median learned potential force over the
    data and :func:`actuation_summary` on the same simulated ``step_runs`` (a snapshot whose rollout blows up is
    recorded as diverged). Sorted by epoch."""
    out = []
    for s in snapshots if snapshots is not None else available_snapshots(run):
        e_s = snapshot_epoch(run, s)
        if e_s > epoch or (s != snapshot and e_s == epoch):
            continue
        out.append(snapshot_row(s, e_s, model if s == snapshot else load_pretrained(run, s), step_runs, data))
    return sorted(out, key=lambda e: e["epoch"])


def snapshot_row(label: str, epoch: int, model: ROLNN, step_runs: dict, data: PuppetDataset) -> dict:
    """One row of :func:`snapshot_scan`: the median learned potential force over the data and
    :func:`actuation_summary` on the simulated ``step_runs`` (``{"diverged": message}`` where the rollout blows
    up)."""
    g = latent_term_scales(model, data.q_rec[:, ::4], data.qd_rec[:, ::4])["potential"]
    try:
        row = {"median_potential_force": g, **actuation_summary(actuation_agreement(model, step_runs))}
    except FloatingPointError as exc:
        row = {"median_potential_force": g, "diverged": str(exc)}
    return {"snapshot": label, "epoch": epoch, **row}


# ----------------------------------------------------------------------------- the chapter's tables (markdown)
