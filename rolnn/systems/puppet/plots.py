"""The puppet chapter's figures: one function per figure, each returns a matplotlib ``Figure``."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from rolnn.plotting import CONTROLLER_STYLE, PEND_COLORS, colormap, controller_label, finish_time_axes, plot_images
from rolnn.systems.puppet.ablations import final_ratios
from rolnn.systems.puppet.experiments import LABELS, frame_states
from rolnn.systems.puppet.render import render_states

if TYPE_CHECKING:
    from rolnn.systems.puppet.scene import Puppet


def plot_speed_profiles(t: np.ndarray, profiles: np.ndarray) -> Figure:
    """Paper Fig. monkey:speed_profiles (our definitions): the six speed profiles s_j(t), (6, T)."""
    fig = Figure(figsize=(10, 4))
    axes = fig.subplots(2, 3, sharex=True, sharey=True).ravel()
    for j, ax in enumerate(axes):
        ax.plot(t, profiles[j], color="#8c564b")
        ax.set_title(f"$s_{j + 1}(t)$", fontsize=9)
        ax.axhline(0, color="0.7", lw=0.6)
    for ax in axes[3:]:
        ax.set_xlabel("t [s]")
    axes[0].set_ylabel("[rad/s]")
    axes[3].set_ylabel("[rad/s]")
    fig.suptitle("speed profiles of the puppet commands u(t) = s_j(t) V_i")
    fig.tight_layout()
    return fig


def plot_keypoints(frames: list[np.ndarray], labels: list[str]) -> Figure:
    """The 117 tracked points (117, 3) of a few frames, front (x-z) and side (y-z) views."""
    fig = Figure(figsize=(8, 4.2))
    ax = fig.subplots(1, 2, sharey=True)
    colors = colormap(len(frames))
    for pts, lab, col in zip(frames, labels, colors, strict=True):
        ax[0].scatter(pts[:, 0], pts[:, 2], s=6, color=col, label=lab)
        ax[1].scatter(pts[:, 1], pts[:, 2], s=6, color=col)
    ax[0].set_xlabel("x [m]")
    ax[1].set_xlabel("y [m]")
    ax[0].set_ylabel("z [m]")
    for a in ax:
        a.set_aspect("equal")
    # below the axes: a legend inside would cover the keypoints
    fig.legend(*ax[0].get_legend_handles_labels(), fontsize=8, loc="lower center", ncol=min(len(frames), 4),
               frameon=False, markerscale=2)
    ax[0].set_title("front view")
    ax[1].set_title("side view")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return fig


def _wrap_label(label: str) -> str:
    """A row label on two lines at its parenthesis ("reference 1 (73 mm away)"), so that it fits a frame's height."""
    return label.replace(" (", "\n(", 1)


def plot_puppet_frames(frames: np.ndarray, reference: np.ndarray, times: list[float], row_labels: list[str],
                       ghost: float = 0.4) -> Figure:
    """Paper Fig. monkey:frames_regulation from rendered frames: ``frames`` (R, K, H, W, 3) uint8 of R runs at
    K times, each blended with the rendered reference ``reference`` (R, H, W, 3) drawn as a ghost (weight
    ``ghost``); the last column shows the reference alone."""
    frames, reference = np.asarray(frames), np.asarray(reference)
    if frames.ndim != 5 or reference.shape != (frames.shape[0], *frames.shape[2:]):
        raise ValueError(f"frames must be (R, K, H, W, 3) and reference (R, H, W, 3); got {frames.shape}, "
                         f"{reference.shape}")
    n_rows, n_cols = frames.shape[:2]
    fig = Figure(figsize=(1.9 * (n_cols + 1), 2.2 * n_rows + 0.3))
    axes = np.atleast_2d(fig.subplots(n_rows, n_cols + 1, squeeze=False))
    for r in range(n_rows):
        ref = reference[r].astype(float)
        for k in range(n_cols):
            img = (1 - ghost) * frames[r, k].astype(float) + ghost * ref
            axes[r, k].imshow(img.astype(np.uint8))
            if r == 0:
                axes[r, k].set_title(f"t = {times[k]:.1f} s", fontsize=9)
        axes[r, -1].imshow(reference[r])
        if r == 0:
            axes[r, -1].set_title("reference", fontsize=9)
        axes[r, 0].set_ylabel(_wrap_label(row_labels[r]), fontsize=9)
    for a in axes.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    return fig


def plot_puppet_keypoint_frames(frames: np.ndarray, reference: np.ndarray, times: list[float],
                                row_labels: list[str]) -> Figure:
    """The fallback of :func:`plot_puppet_frames` without OpenGL: keypoints (R, K, 117, 3) in the front (x-z)
    view at K times, with the reference keypoints (R, 117, 3) in grey."""
    frames, reference = np.asarray(frames), np.asarray(reference)
    n_rows, n_cols = frames.shape[:2]
    fig = Figure(figsize=(1.9 * n_cols, 2.3 * n_rows + 0.3))
    axes = np.atleast_2d(fig.subplots(n_rows, n_cols, squeeze=False, sharex=True, sharey=True))
    for r in range(n_rows):
        for k in range(n_cols):
            a = axes[r, k]
            a.scatter(reference[r, :, 0], reference[r, :, 2], s=4, color="0.7", label="reference")
            a.scatter(frames[r, k, :, 0], frames[r, k, :, 2], s=4, color="#1f77b4", label="puppet")
            a.set_aspect("equal")
            if r == 0:
                a.set_title(f"t = {times[k]:.1f} s", fontsize=9)
        axes[r, 0].set_ylabel(_wrap_label(row_labels[r]), fontsize=9)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), fontsize=8, loc="lower center", ncol=2, frameon=False,
               markerscale=2)  # outside the panels, which the points fill
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


def plot_puppet_controls(t: np.ndarray, controls: list[np.ndarray], labels: list[str]) -> Figure:
    """Paper Fig. monkey:control_signal_trajs: the commanded bar angular velocity u(t) = (r_x, r_y, r_z)
    (T, 3) of each regulation run, one panel per run."""
    fig = Figure(figsize=(9, 2.6))
    axes = fig.subplots(1, len(controls), sharey=True, squeeze=False)[0]
    for a, u, lab in zip(axes, controls, labels, strict=True):
        for i, (c, name) in enumerate(zip(PEND_COLORS, ("$r_x$", "$r_y$", "$r_z$"), strict=True)):
            a.plot(t[: len(u)], u[:, i], color=c, lw=1.2, label=name)
        a.axhline(0.0, color="0.5", lw=0.6)
        a.set_title(lab, fontsize=9)
    axes[0].set_ylabel("u [rad/s]")
    axes[0].legend(fontsize=7)
    return finish_time_axes(fig, axes)


def plot_puppet_distances(t: np.ndarray, distances: dict[str, list[np.ndarray]], ref_labels: list[str]) -> Figure:
    """Mean keypoint distance to the reference [mm] over time, one panel per reference, one line per
    controller (``distances[name]`` is a list of (T,) arrays, one per reference; labels and colours from
    :data:`rolnn.plotting.CONTROLLER_STYLE`)."""
    n = len(ref_labels)
    fig = Figure(figsize=(9, 2.8))
    axes = fig.subplots(1, n, sharey=True, squeeze=False)[0]
    spare = iter(colormap(len(distances)))
    colors = {name: CONTROLLER_STYLE.get(name, (None, None))[1] or next(spare) for name in distances}
    for r, a in enumerate(axes):
        for name, ds in distances.items():
            a.plot(t[: len(ds[r])], ds[r], color=colors[name], lw=1.3, label=controller_label(name, LABELS))
        a.set_title(ref_labels[r], fontsize=9)
        a.set_ylim(bottom=0)
    axes[0].set_ylabel("mean keypoint distance [mm]")
    handles, names = axes[0].get_legend_handles_labels()  # one legend below the panels, off every curve
    fig.legend(handles, names, fontsize=8, loc="lower center", ncol=min(len(names), 3), frameon=False)
    for a in axes:
        a.set_xlabel("t [s]")
    fig.set_size_inches(9, 2.8 + 0.25 * ((len(names) + 2) // 3))
    fig.tight_layout(rect=(0, 0.1 + 0.05 * ((len(names) + 2) // 3), 1, 1))
    return fig


def plot_actuation_check(cos: np.ndarray, ratio: np.ndarray, start_labels: list[str], command_labels: list[str],
                         seconds: float, diverged: np.ndarray | None = None) -> Figure:
    """The learned input model against the simulation (rolnn.systems.puppet.checks.actuation_check): per start
    (rows) and step command (columns) the cosine between the predicted and the true input effect on the
    keypoints after ``seconds`` (1: right direction, -1: opposite) and the magnitude ratio predicted / true
    (log scale); NaN cells (commands that do not move the puppet) are marked "n/a", ``diverged`` cells (bool,
    same shape; scored as cosine -1) "div" (short: a cell holds a few characters once the figure is shrunk to the
    page)."""
    cos, ratio = np.asarray(cos, dtype=float), np.asarray(ratio, dtype=float)
    if cos.shape != ratio.shape or cos.shape != (len(start_labels), len(command_labels)):
        raise ValueError(f"cos and ratio must be (starts, commands) = ({len(start_labels)}, {len(command_labels)}); "
                         f"got {cos.shape}, {ratio.shape}")
    lost = np.zeros(cos.shape, dtype=bool) if diverged is None else np.asarray(diverged, dtype=bool)
    if lost.shape != cos.shape:
        raise ValueError(f"diverged must have the shape of cos {cos.shape}, got {lost.shape}")
    fig = Figure(figsize=(9, 0.6 * len(start_labels) + 1.6))
    axes = fig.subplots(1, 2)
    panels = [(cos, "RdBu", -1.0, 1.0, "cosine (predicted, true)", "{:.2f}"),
              (np.log10(np.maximum(ratio, 1e-12)), "PuOr", -1.5, 1.5, "log10 |predicted| / |true|", "{:.1f}")]
    for a, (val, cmap, lo, hi, title, fmt) in zip(axes, panels, strict=True):
        im = a.imshow(val, cmap=cmap, vmin=lo, vmax=hi, aspect="auto")
        for (i, j), v in np.ndenumerate(val):
            a.text(j, i, "div" if lost[i, j] else "n/a" if np.isnan(v) else fmt.format(v), ha="center",
                   va="center", fontsize=7)
        a.set_xticks(range(len(command_labels)), command_labels)
        a.set_yticks(range(len(start_labels)), start_labels if a is axes[0] else [""] * len(start_labels))
        a.set_title(title, fontsize=9)
        a.set_xlabel(f"step command (held {seconds:g} s)")
        fig.colorbar(im, ax=a, shrink=0.8)
    fig.tight_layout()
    return fig


def plot_prediction_check(t: np.ndarray, error_mm: np.ndarray, motion_mm: np.ndarray, labels: list[str],
                          diverged_at_s: np.ndarray | None = None) -> Figure:
    """Open-loop prediction of new commands (rolnn.systems.puppet.checks.prediction_check): the model's error and
    the puppet's own motion from its start [mm] over time ``t`` (T,), one panel per command (arrays (C, T)). A
    rollout that diverged (``diverged_at_s`` (C,), NaN: did not; its error is inf from there) ends at a red line
    and says so in its panel's title."""
    t = np.asarray(t, dtype=float)
    error_mm, motion_mm = np.asarray(error_mm, dtype=float), np.asarray(motion_mm, dtype=float)
    n = len(labels)
    if error_mm.shape != motion_mm.shape or error_mm.shape != (n, t.size):
        raise ValueError(f"error_mm and motion_mm must be (commands, times) = ({n}, {t.size})")
    at = np.full(n, np.nan) if diverged_at_s is None else np.asarray(diverged_at_s, dtype=float)
    if at.shape != (n,):
        raise ValueError(f"diverged_at_s must have one time per command ({n}), got shape {at.shape}")
    fig = Figure(figsize=(9, 2.6))
    axes = fig.subplots(1, n, sharey=True, squeeze=False)[0]
    for a, e, mo, lab, d in zip(axes, error_mm, motion_mm, labels, at, strict=True):
        a.plot(t, np.where(np.isfinite(e), e, np.nan), color="#1f77b4", lw=1.4,
               label="RO-LNN open-loop prediction error")
        a.plot(t, mo, "--", color="#7f7f7f", lw=1.2, label="motion of the puppet from its start")
        if np.isfinite(d):
            a.axvline(d, color="#d62728", lw=1.0)
            lab = f"{lab} (diverged at {d:.2f} s)"
        a.set_title(lab, fontsize=9)
        a.set_ylim(bottom=0)
    axes[0].set_ylabel("mean keypoint distance [mm]")
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8, loc="lower center", ncol=2, frameon=False)
    for a in axes:
        a.set_xlabel("t [s]")
    fig.set_size_inches(9, 3.0)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    return fig


def plot_regulation_frames(puppet: Puppet, runs: list, targets: list, times: list[float], record_every: int,
                           ref_labels: list[str], render: bool = True) -> Figure:
    """Paper Fig. monkey:frames_regulation: frames of the regulation ``runs`` (PuppetRun, one per reference) at
    ``times`` [s] next to each reference, rendered offscreen (``render`` and every run finished), else drawn as
    keypoints (no OpenGL on the machine)."""
    frames = [frame_states(r, times, puppet.params.timestep, record_every) for r in runs]
    why = "" if render else "rendering off (render=False: no OpenGL renderer found on this machine)"
    if render and any(r.error is not None for r in runs):
        why = "a run diverged (its frames are NaN)"
    elif render:
        rendered, why = render_states(np.concatenate([f[0] for f in frames] + [np.stack([x.qpos for x in targets])]))
        if rendered is not None:
            k = len(times)
            imgs = rendered.images[: k * len(runs)].reshape(len(runs), k, *rendered.images.shape[1:])
            return plot_puppet_frames(imgs, rendered.images[k * len(runs):], times, ref_labels)
        warnings.warn(f"the puppet frames could not be rendered ({why}); drawing its keypoints instead", stacklevel=2)
    nb = puppet.n_body
    kps = np.stack([f[1][:, :nb].reshape(len(times), puppet.n_points, 3) for f in frames])
    fig = plot_puppet_keypoint_frames(kps, np.stack([x.q[:nb].reshape(puppet.n_points, 3) for x in targets]), times,
                                      ref_labels)
    fig.text(0.5, 0.0, f"keypoints, not a rendering: {why}", ha="center", va="bottom", fontsize=7, color="0.4")
    fig.render_failure = why  # for the caller (and the tests): why these are keypoints
    return fig


def plot_setting(puppet: Puppet) -> tuple[Figure | None, str | None, str | None]:
    """Paper Fig. monkey_setting: the settled puppet from the front and the side, rendered offscreen. Returns the
    figure, the GL backend that drew it and, where no OpenGL works on this machine, (None, None, the reason)."""
    qpos0, _ = puppet.initial_state()
    scene, why = render_states(np.stack([qpos0, qpos0]), camera=None)
    if scene is None:
        return None, None, why
    side, _ = render_states(qpos0[None], camera={"azimuth": 0.0})
    return plot_images([scene.images[0], side.images[0]], ["front", "side"]), scene.backend, None


def plot_ablations(record: dict, reached_fraction: float, predictive_cos: float) -> Figure:
    """The puppet ablations (:func:`rolnn.systems.puppet.ablations.record`): per ablation the median step-response
    cosine (the bar; the dashed line: ``predictive_cos``) and the validation regulation's final / initial
    distance per reference (dots; the dashed line: ``reached_fraction``, a reference reached)."""
    rows = record["ablations"]
    names = list(rows)
    fig = Figure(figsize=(9, 3.4))
    ax = fig.subplots(1, 2)
    x = np.arange(len(names))
    cos = [rows[n]["actuation"].get("median_cos", np.nan) for n in names]
    colors = ["#2ca02c" if n == record.get("adopted") else "#7f7f7f" for n in names]
    ax[0].bar(x, np.nan_to_num(cos), color=colors)
    for i, c in enumerate(cos):
        if np.isnan(c):
            ax[0].text(i, 0.02, "diverged", ha="center", rotation=90, fontsize=8)
    ax[0].axhline(predictive_cos, ls="--", color="k", lw=0.8)
    ax[0].axhline(0, color="0.6", lw=0.6)
    ax[0].set_ylim(-1, 1)
    ax[0].set_ylabel("median cosine")
    ax[0].set_title("step responses: predicted vs true input effect", fontsize=9)
    for i, n in enumerate(names):
        r = [np.nan if np.isinf(v) else v for v in final_ratios(rows[n]["regulation"])]  # diverged: not drawn
        ax[1].scatter(np.full(len(r), i), r, color=colors[i], s=18, zorder=3)
    ax[1].axhline(reached_fraction, ls="--", color="k", lw=0.8)
    ax[1].axhline(1, color="0.6", lw=0.6)
    ax[1].set_ylim(bottom=0)
    ax[1].set_ylabel("final / initial distance")
    ax[1].set_title("validation regulation (RO-LNN lift)", fontsize=9)
    for a in ax:
        a.set_xticks(x, names, rotation=25, ha="right", fontsize=8)
    fig.tight_layout(w_pad=2.5)
    return fig


def animate_puppet(puppet: Puppet, run: object, target: object, record_every: int, n_frames: int = 40,
                   fps: int = 8, ghost: float = 0.35) -> tuple[bytes | None, str]:
    """A GIF (bytes) of one regulation run (a PuppetRun), rendered offscreen at ``n_frames`` times over the run and
    blended with the rendered reference ``target`` as a ghost; a frame counter in the corner. Returns (None, why)
    where no OpenGL works on this machine (the chapter then keeps its still frames), else (gif, "")."""
    import io

    from PIL import Image, ImageDraw

    duration = (len(run.traj.meta["qpos"]) - 1) * puppet.params.timestep * record_every
    times = list(np.linspace(0.0, duration, n_frames))
    qpos, _ = frame_states(run, times, puppet.params.timestep, record_every)
    rendered, why = render_states(np.concatenate([qpos, target.qpos[None]]))
    if rendered is None:
        return None, why
    ref = rendered.images[-1].astype(float)
    frames = []
    for img, tt in zip(rendered.images[:-1], times, strict=True):
        im = Image.fromarray(((1 - ghost) * img.astype(float) + ghost * ref).clip(0, 255).astype(np.uint8))
        ImageDraw.Draw(im).text((6, 6), f"t = {tt:.1f} s", fill=(0, 0, 0))
        frames.append(im)
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return buf.getvalue(), ""
