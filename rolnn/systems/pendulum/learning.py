"""The learning chapter (02): the committed training run, the model's quality on the test set and the residual
angle of eq. riemannian_angle_between_image_and_nullspace over the snapshots.

The tables are markdown strings; the numbers go to ``results/training.json`` through the chapter.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from rolnn.core.checkpoints import available_snapshots, checkpoint_dir, snapshot_epoch
from rolnn.core.model import ROLNN, load_pretrained
from rolnn.core.training import DT, TrainSettings, make_windows, train
from rolnn.evaluation import (
    dynamics_summary,
    feedforward_error,
    prediction_check,
    reconstruction_rmse,
    riemannian_angles,
    rollout_errors,
)
from rolnn.systems.pendulum.config import PendulumParams, PendulumScale
from rolnn.systems.pendulum.data import Dataset, generate_dataset
from rolnn.systems.pendulum.mechanics import AugmentedPendulum
from rolnn.systems.pendulum.problems import tracking_problems
from rolnn.systems.pendulum.setup import PendulumSetup


def settings_table(settings: TrainSettings) -> str:
    """Markdown: every training setting of a run."""
    return "| setting | value |\n|---|---|\n" + "\n".join(f"| `{k}` | {v} |" for k, v in settings.to_dict().items())


def demo_training(scale: PendulumScale, params: PendulumParams) -> list[dict]:
    """A demonstration run of ``scale.demo_epochs`` epochs on 200 windows of the scale's training set, in a
    temporary folder (a quick build shows the training loop work without touching the committed run)."""
    demo = TrainSettings(n_windows=200, epochs=scale.demo_epochs, snapshots=(), checkpoint_every=1)
    tmp = Path(tempfile.mkdtemp())
    windows = make_windows(generate_dataset(scale.train_set, params, progress=False), demo.n_windows, demo.horizon)
    return train(windows, tmp, demo, manifest=tmp / "MANIFEST.json", progress=False)[1]


def committed_run(run: str) -> tuple[list[dict], str, int, float]:
    """The committed run ``run``: its log up to the model the chapter evaluates (``final``, else ``latest``), that
    model's name and epoch, and the training seconds up to it."""
    log = json.loads((checkpoint_dir() / run / "log.json").read_text())["epochs"]
    best = "final" if "final" in available_snapshots(run) else "latest"
    reached = snapshot_epoch(run, best)
    log = [e for e in log if e["epoch"] <= reached]
    return log, best, reached, sum(e["seconds"] for e in log)


def model_quality(model: ROLNN, test: Dataset, n_rollouts: int, seed: int) -> dict:
    """The model on the test set: reconstruction RMSE of q, qd, and the rollout RMSE after 10 steps and after
    1 s (or the longest window the runs allow) from ``n_rollouts`` test states."""
    rec_q, rec_qd = reconstruction_rmse(model, test.q, test.qd)
    roll10 = rollout_errors(model, test.q, test.qd, test.tau, DT, 10, n_starts=n_rollouts, seed=seed)
    horizon = min(1000, test.q.shape[1] - 1)
    roll1s = rollout_errors(model, test.q, test.qd, test.tau, DT, horizon, n_starts=n_rollouts, seed=seed)
    return {"rec_q": rec_q, "rec_qd": rec_qd, "roll10": roll10, "roll1s": roll1s, "horizon_1s": horizon}


def quality_table(qual: dict, pend: dict | None) -> str:
    """Markdown: :func:`model_quality`, and the PCA and nonlinear floor of the system chapter (``pend``) if given."""
    r10, r1 = qual["roll10"], qual["roll1s"]
    rows = [("reconstruction RMSE of q", f"{qual['rec_q']:.4f}"),
            ("reconstruction RMSE of qd", f"{qual['rec_qd']:.4f}"),
            ("rollout RMSE of q / qd after 10 steps", f"{r10['final_rmse_q']:.2e} / {r10['final_rmse_qd']:.2e}"),
            (f"rollout RMSE of q / qd after {qual['horizon_1s']} steps",
             f"{r1['final_rmse_q']:.3f} / {r1['final_rmse_qd']:.3f}")]
    if pend is not None:
        rows += [("3-D PCA reconstruction RMSE of q (previous chapter)", f"{pend['pca_rmse']['3']:.4f}"),
                 ("nonlinear floor h(q_pend, 0) (previous chapter)", f"{pend['nonlinear_floor_rmse']:.4f}")]
    return "| quantity | value |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)


def angle_sample(test: Dataset, n_samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n_samples`` test states (q, qd) drawn without replacement (seeded)."""
    n = test.q.shape[-1]
    flat_q, flat_qd = test.q.reshape(-1, n), test.qd.reshape(-1, n)
    pick = np.random.default_rng(seed).choice(flat_q.shape[0], size=min(n_samples, flat_q.shape[0]), replace=False)
    return flat_q[pick], flat_qd[pick]


def snapshots_upto(run: str, best: str, reached: int) -> list[tuple[int, str]]:
    """(epoch, snapshot name) of every ``epoch_*`` snapshot of ``run`` up to epoch ``reached``, then the evaluated
    model ``best`` (a later entry of the same epoch replaces an earlier one where a caller builds a dict)."""
    names = [s for s in available_snapshots(run) if s.startswith("epoch_")] + [best]
    return [(e, n) for e, n in ((snapshot_epoch(run, n), n) for n in names) if e <= reached]


def angles_by_epoch(run: str, best: str, reached: int, system: AugmentedPendulum, q: np.ndarray, qd: np.ndarray
                    ) -> dict[int, np.ndarray]:
    """The Riemannian angles (rad) at the states q, qd of every snapshot of ``run`` up to epoch ``reached`` and of
    the evaluated model ``best``, by epoch."""
    return {epoch: riemannian_angles(load_pretrained(run, name), system, q, qd)
            for epoch, name in snapshots_upto(run, best, reached)}


def dynamics_by_epoch(run: str, best: str, reached: int, system: AugmentedPendulum, test: Dataset, n_states: int,
                      seed: int) -> dict[int, dict[str, float]]:
    """The checks of the learned latent dynamics (:func:`rolnn.evaluation.dynamics_summary`,
    :func:`rolnn.evaluation.prediction_check`) for every snapshot of ``run`` up to epoch ``reached`` and the
    evaluated model ``best``, at ``n_states`` test samples (states with the force recorded there): per epoch the
    medians of the gravity norm ratio, its cosine, the gravity-acceleration error and the acceleration error
    under the recorded forces (and its 90th percentile)."""
    n = system.n
    q, qd = test.q[:, :-1].reshape(-1, n), test.qd[:, :-1].reshape(-1, n)
    tau = test.tau[:, :-1].reshape(-1, n)  # the force recorded at each sample acts from it on
    pick = np.random.default_rng(seed).choice(q.shape[0], size=min(n_states, q.shape[0]), replace=False)
    out = {}
    for epoch, name in snapshots_upto(run, best, reached):
        model = load_pretrained(run, name)
        p = prediction_check(model, test.q, test.qd, test.tau, DT, PREDICTION_HORIZONS, n_starts=20, seed=seed,
                             coordinates=lambda x: system.h_inv(x)[..., :3])
        out[epoch] = {**dynamics_summary(model, system, q[pick], qd[pick], tau[pick]),
                      "prediction_error_rad": {h: v["error"] for h, v in p.items()},
                      "prediction_motion_rad": {h: v["motion"] for h, v in p.items()}}
    return dict(sorted(out.items()))


FEEDFORWARD_CIRCLES = 3
"""How many of chapter 04's tracking circles (its first ones: same seed, same draw) check (c) uses per snapshot."""


def feedforward_by_epoch(setup: PendulumSetup, run: str, reached: int, duration: float,
                         n_circles: int = FEEDFORWARD_CIRCLES, seed: int = 0) -> dict[int, dict[str, float]]:
    """Check (c) for every snapshot of ``run`` up to epoch ``reached`` and the set-up's model (its best snapshot):
    the lifted feedforward error (:func:`rolnn.evaluation.feedforward_error`, every 50th state of ``duration`` s) on
    the first ``n_circles`` of chapter 04's tracking circles (seed ``seed``, drawn once, inside the latent box of
    the set-up's model as chapter 04 draws them), the same circles for every snapshot. Per epoch the median over
    circles of the learned error and of the nominal one (the true system pulled back through that snapshot's
    embedding)."""
    n_steps = int(round(duration / DT))
    system, final, best = setup.system, setup.model, setup.snapshot
    problems, _ = tracking_problems(n_circles, seed, n_steps, system, setup.joint_box, latent_box=setup.latent_box)
    times = np.arange(n_steps)[::50] * DT
    out = {}
    for epoch, name in snapshots_upto(run, best, reached):
        model = final if name == best else load_pretrained(run, name)
        ff = [feedforward_error(model, system, ref, times) for _, _, ref in problems]
        out[epoch] = {"feedforward_error": float(np.median([f["median_relative"] for f in ff])),
                      "feedforward_nominal": float(np.median([f["nominal_median_relative"] for f in ff]))}
    return dict(sorted(out.items()))


PREDICTION_HORIZONS = (0.1, 0.5, 1.0)
"""The horizons [s] of the open-loop prediction check of the pendulum's joint angles (issue: latent dynamics)."""


CONVERGENCE_RULE = {"loss_fall": 0.05, "loss_window": 0.2, "angle_fall_deg": 1.0, "angle_window": 250,
                    "gravity_error_fall": 0.05, "gravity_window": 500}
"""When a run trains on: while its loss fell by more than ``loss_fall`` (5 %) over the last ``loss_window`` (20 %) of
its epochs, its median residual angle by more than ``angle_fall_deg`` (1 deg) over the last ``angle_window`` (250)
epochs, or (since December 18, 2026) its median gravity-acceleration error by more than ``gravity_error_fall``
(5 percentage points) over the last ``gravity_window`` (500) epochs. The first two are the rule the `paper` run was
continued by (training.PAPER_PENDULUM_SETTINGS); the third watches the latent dynamics."""


def convergence_verdict(log: list[dict], residual: dict[int, float], dyn: dict[int, dict]) -> dict:
    """:data:`CONVERGENCE_RULE` applied to a run: its epoch log, the median residual angle [deg] and the dynamics
    checks (:func:`dynamics_by_epoch`) of its snapshots. Per criterion the measured fall and whether it asks to
    train on (a criterion without snapshots far enough back cannot ask), and ``continue``."""
    r = CONVERGENCE_RULE
    last = log[-1]["epoch"]
    loss = {int(e["epoch"]): float(e["total"]) for e in log}
    start = min(loss, key=lambda e: abs(e - (1 - r["loss_window"]) * last))
    loss_fall = 1 - loss[last] / loss[start] if loss[start] > 0 else 0.0

    def fall(values: dict[int, float], window: int) -> float | None:
        epochs = sorted(e for e in values if e <= last)
        if not epochs or epochs[-1] - epochs[0] < window:
            return None
        end = epochs[-1]
        before = max(e for e in epochs if e <= end - window)
        return values[before] - values[end]

    angle_fall = fall(residual, r["angle_window"])
    grav_fall = fall({e: d["gravity_acceleration_error"] for e, d in dyn.items()}, r["gravity_window"])
    out = {"epoch": int(last), "loss_fall": loss_fall, "loss_from_epoch": int(start),
           "angle_fall_deg": angle_fall, "gravity_error_fall": grav_fall,
           "loss_asks": loss_fall > r["loss_fall"],
           "angle_asks": angle_fall is not None and angle_fall > r["angle_fall_deg"],
           "gravity_asks": grav_fall is not None and grav_fall > r["gravity_error_fall"]}
    out["continue"] = out["loss_asks"] or out["angle_asks"] or out["gravity_asks"]
    return out


def convergence_text(v: dict) -> str:
    """One paragraph: :func:`convergence_verdict` in words."""
    r = CONVERGENCE_RULE

    def part(value: float | None, unit: str, scale: float = 1.0) -> str:
        return "not measurable (no snapshot far enough back)" if value is None else f"{scale * value:.2f}{unit}"

    parts = [f"the loss fell by {100 * v['loss_fall']:.1f} % since epoch {v['loss_from_epoch']} (rule: "
             f"{100 * r['loss_fall']:.0f} %)",
             f"the median residual angle by {part(v['angle_fall_deg'], ' deg')} over {r['angle_window']} epochs "
             f"(rule: {r['angle_fall_deg']:g} deg)",
             f"the median gravity-acceleration error by {part(v['gravity_error_fall'], ' percentage points', 100)} "
             f"over {r['gravity_window']} epochs (rule: {100 * r['gravity_error_fall']:.0f})"]
    asks = [name for name, key in (("the loss", "loss_asks"), ("the angle", "angle_asks"),
                                   ("the gravity error", "gravity_asks")) if v[key]]
    verdict = (f"the rule asks to train on ({', '.join(asks)})" if asks else "the rule would stop here")
    return f"Convergence rule at epoch {v['epoch']}: {'; '.join(parts)}: {verdict}."


def dynamics_text(final: dict[str, float], epoch: int, n_states: int) -> str:
    """Markdown: checks (a)-(c) of the latent dynamics at the model's ``epoch`` (``final``: one entry of
    :func:`dynamics_by_epoch` with :func:`feedforward_by_epoch`'s), medians over ``n_states`` test samples."""
    return (f"At epoch {epoch} the learned latent gravity has {final['gravity_norm_ratio']:.2f} times the size of the "
            f"true gravity pulled back through the same embedding, at a cosine of {final['gravity_cosine']:.2f} "
            f"(medians over {n_states} test samples); the gravity acceleration $M^{{-1}} g$ errs by "
            f"{100 * final['gravity_acceleration_error']:.0f} % and the latent acceleration under the recorded forces "
            f"by {100 * final['acceleration_error']:.0f} % (median); the feedforward it lifts onto the first "
            f"{FEEDFORWARD_CIRCLES} tracking circles of chapter 04 errs by {100 * final['feedforward_error']:.0f} % "
            f"(the true system pulled back through the same embedding: {100 * final['feedforward_nominal']:.0f} %). "
            + ("The loss and the angle do not show this: the latent dynamics are far from the true ones where the "
               "training stopped." if final["gravity_acceleration_error"] > 0.1 else
               "The latent dynamics are close to the true ones pulled back (below 10 %)."))


def dynamics_table(dyn: dict[int, dict[str, float]]) -> str:
    """Markdown: :func:`dynamics_by_epoch`."""
    hs = list(next(iter(dyn.values()))["prediction_error_rad"]) if dyn else []
    ff = bool(dyn) and all("feedforward_error" in d for d in dyn.values())
    head = ("| epoch | gravity: norm ratio to the true one pulled back | cosine | error of M^-1 g | error of the "
            "latent acceleration under the recorded force (median / p90) | "
            + ("lifted feedforward error on the circles (nominal) | " if ff else "")
            + " | ".join(f"joint-angle error after {h} s [rad]" for h in hs) + " |\n|---|---|---|---|---|"
            + "---|" * (len(hs) + ff) + "\n")
    return head + "\n".join(
        f"| {e} | {d['gravity_norm_ratio']:.2f} | {d['gravity_cosine']:.2f} | "
        f"{100 * d['gravity_acceleration_error']:.0f} % | {100 * d['acceleration_error']:.0f} % / "
        f"{100 * d['acceleration_error_p90']:.0f} % | "
        + (f"{100 * d['feedforward_error']:.0f} % ({100 * d['feedforward_nominal']:.0f} %) | " if ff else "")
        + " | ".join(f"{d['prediction_error_rad'][h]:.3f} (motion {d['prediction_motion_rad'][h]:.3f})" for h in hs)
        + " |" for e, d in dyn.items())


def residual_statistics(angles: dict[int, np.ndarray]) -> dict[int, dict[str, float]]:
    """Per epoch the median and quartiles of the residual 90 deg - alpha [deg]."""
    def stats(a: np.ndarray) -> dict[str, float]:
        r = 90 - np.degrees(a)
        return {"median_deg": float(np.median(r)), "q25_deg": float(np.percentile(r, 25)),
                "q75_deg": float(np.percentile(r, 75))}

    return {e: stats(a) for e, a in sorted(angles.items())}


def residual_table(stats: dict[int, dict[str, float]]) -> str:
    """Markdown: :func:`residual_statistics` per epoch."""
    return ("| epoch | median residual 90 deg - alpha | quartiles |\n|---|---|---|\n" + "\n".join(
        f"| {e} | {s['median_deg']:.2f} deg | {s['q25_deg']:.2f} - {s['q75_deg']:.2f} deg |" for e, s in stats.items()))


def results_table(summary: dict) -> str:
    """Markdown: the chapter's headline numbers."""
    rows = (("epochs reached", summary["epochs_reached"]), ("final loss", summary["final_loss"]["total"]),
            ("rollout RMSE of qd, 10 steps", summary["rollout_rmse_h10"]["qd"]),
            ("rollout RMSE of qd, 1 s", summary["rollout_rmse_1s"]["qd"]))
    return "| result | value |\n|---|---|\n" + "\n".join(f"| {k} | {v:.4g} |" for k, v in rows)


def stress_test_table(variant: str, coupling: float, reached: int, median_deg: float, c_coupling: float,
                      c_epoch: int, c_median_deg: float, exact: dict) -> str:
    """Markdown: the residual of this chapter's model and of the coupled stress test against the exact
    Euclidean-orthogonal projection's at their couplings (results/orthogonality.json)."""
    return ("| model | learned: median residual angle | exact Euclidean-orthogonal projection: median |\n"
            "|---|---|---|\n"
            f"| {variant} (coupling {coupling:g}), epoch {reached} | {median_deg:.2f} deg | "
            f"{exact[str(float(coupling))]['median']:.2f} deg |\n"
            f"| coupled (coupling {c_coupling:g}), epoch {c_epoch} | {c_median_deg:.2f} deg | "
            f"{exact[str(float(c_coupling))]['median']:.2f} deg |")
