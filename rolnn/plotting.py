"""Figures of the book: one function per figure, each returns a matplotlib ``Figure``.

No backend is chosen here; :func:`save_figure` is the one place that writes figures to disk.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from rolnn.paths import figures_dir

PEND_COLORS = ("#1f77b4", "#2ca02c", "#d62728")
"""One colour per pendulum link (and per latent axis in the shared plots)."""

PAGE_WIDTH_IN = 7.0
"""The width of the book's text column: a figure wider than this is shrunk on the page, and its text with it."""


MIN_FONT_PT = 8.0


FIGURE_DPI = 150


def apply_page_style(fig: Figure) -> Figure:
    """The book's one figure style, applied in place: at most :data:`PAGE_WIDTH_IN` wide (the height scaled with
    it), every text at least :data:`MIN_FONT_PT` on the page, :data:`FIGURE_DPI` dpi, laid out again."""
    w, h = fig.get_size_inches()
    if w > PAGE_WIDTH_IN:
        fig.set_size_inches(PAGE_WIDTH_IN, h * max(PAGE_WIDTH_IN / w, 0.75), forward=False)
    for text in fig.findobj(lambda a: hasattr(a, "get_fontsize") and hasattr(a, "set_fontsize")):
        if text.get_fontsize() < MIN_FONT_PT:
            text.set_fontsize(MIN_FONT_PT)
    fig.set_dpi(FIGURE_DPI)
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    return fig


def save_figure(fig: Figure, name: str, directory: Path | None = None, formats: tuple[str, ...] = ("png",)) -> Path:
    """Write ``fig`` as ``<directory>/<name>.<fmt>`` (default directory: :func:`rolnn.paths.figures_dir`), in the
    book's style (:func:`apply_page_style`, which also changes the figure the notebook then displays)."""
    apply_page_style(fig)
    directory = Path(directory) if directory is not None else figures_dir()
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    for fmt in formats:
        fig.savefig(path.with_suffix(f".{fmt}"), dpi=FIGURE_DPI, bbox_inches="tight")
    _SAVED[name] = fig
    return path.with_suffix(f".{formats[0]}")


_SAVED: dict[str, Figure] = {}


def save_animation(gif: bytes, name: str, directory: Path | None = None) -> Path:
    """Write an animation (GIF bytes, e.g. :func:`rolnn.systems.pendulum.plots.animate_pendulum`) as
    ``<directory>/<name>.gif`` (default :func:`rolnn.paths.figures_dir`) and keep it for :func:`saved_animation`."""
    if not isinstance(gif, bytes) or not gif.startswith(b"GIF8"):
        raise ValueError(f"save_animation({name!r}) needs the bytes of a GIF")
    directory = Path(directory) if directory is not None else figures_dir()
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.gif"
    path.write_bytes(gif)
    _SAVED_ANIMATIONS[name] = gif
    return path


_SAVED_ANIMATIONS: dict[str, bytes] = {}


def saved_animation(name: str) -> object | None:
    """The animation this process last saved as ``name``, as an IPython image (a notebook shows it in a captioned
    cell of its own, as :func:`saved_figure`), None if none."""
    if name not in _SAVED_ANIMATIONS:
        return None
    from IPython.display import Image

    return Image(data=_SAVED_ANIMATIONS[name], format="gif")


def saved_figure(name: str) -> Figure | None:
    """The figure this process last saved as ``name`` (:func:`save_figure`), None if none: a notebook shows each
    figure in a cell of its own (``saved_figure("name")``, input hidden) whose cell metadata gives the book its
    numbered caption (``mystnb.figure``), so that no other output of the computing cell becomes part of it."""
    return _SAVED.get(name)


def finish_time_axes(fig: Figure, axes, title: str = "") -> Figure:
    """Label the time axes, add an optional title, lay out."""
    for a in np.atleast_1d(axes):
        a.set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


LOSS_TERMS = {"ae": r"$\ell_{AE}$", "lnn_latent": r"$\ell_{LNN,d}$", "lnn_full": r"$\ell_{LNN,n}$",
              "weight_decay": r"$w\|\theta\|^2$", "total": "total"}


def plot_loss_curves(log: list[dict]) -> Figure:
    """Each term of eq. loss_RO_LNN against the epoch (log scale), and the term on the input's effect where the
    log has one (``input_effect``, ours: :mod:`rolnn.core.effect`; unweighted, dashed)."""
    fig = Figure(figsize=(6.5, 3.8))
    ax = fig.subplots()
    epochs = np.array([e["epoch"] for e in log])
    for key, label in LOSS_TERMS.items():
        vals = np.array([e[key] for e in log])
        ax.plot(epochs, vals, label=label, lw=2 if key == "total" else 1.2, color="k" if key == "total" else None)
    if log and all(e.get("input_effect") is not None for e in log):
        ax.plot(epochs, [e["input_effect"] for e in log], "--", lw=1.2, color="#9467bd",
                label="input-effect term (ours, unweighted)")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (mean over windows)")
    ax.set_title("training loss of the RO-LNN (each term of paper eq. (10))")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_angle_histograms(angles: dict[int, np.ndarray] | dict[str, np.ndarray], max_histograms: int = 5) -> Figure:
    """Paper Fig. bd_pend:projection_vs_ns_angle_histogram: residual angle 90 deg - alpha per epoch (int keys,
    labelled "epoch e") or per named model (str keys, in the given order); alpha in rad, (N,) each. With more than
    ``max_histograms`` epochs, the histograms of that many (the first, the last and evenly spaced ones between) and,
    right, the median and quartiles of every epoch against the epoch."""
    res = {e: 90.0 - np.degrees(a) for e, a in angles.items()}
    by_epoch = all(isinstance(k, int) for k in res)
    items = sorted(res.items()) if by_epoch else list(res.items())
    curve = by_epoch and len(items) > max_histograms
    if curve:
        pick = sorted({round(x) for x in np.linspace(0, len(items) - 1, max_histograms)})
        shown = [items[i] for i in pick]
    else:
        shown = items
    fig = Figure(figsize=(10, 3.8) if curve else (7, 3.8))
    ax = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.25, 1]}) if curve else [fig.subplots()]
    hi = max(float(np.percentile(np.concatenate([r for _, r in shown]), 99.5)), 1.0)
    bins = np.linspace(0.0, hi, 50)
    cmap = colormap(len(shown))
    for i, (key, r) in enumerate(shown):
        name = f"epoch {key}" if isinstance(key, int) else str(key)
        ax[0].hist(r, bins=bins, histtype="step", lw=1.6, color=cmap[i],
                   label=f"{name} (median {np.median(r):.1f} deg)")
    ax[0].set_xlabel(r"residual angle $90^\circ - \alpha$ [deg]")
    ax[0].set_ylabel("count of test samples")
    ax[0].legend(fontsize=8, loc="upper right")
    if curve:
        epochs = np.array([e for e, _ in items])
        q25, q50, q75 = np.array([np.percentile(r, [25, 50, 75]) for _, r in items]).T
        ax[1].fill_between(epochs, q25, q75, color="#1f77b4", alpha=0.25, lw=0, label="quartiles")
        ax[1].plot(epochs, q50, "o-", color="#1f77b4", ms=3, label="median")
        ax[1].set_xlabel("epoch")
        ax[1].set_ylabel(r"$90^\circ - \alpha$ [deg]")
        ax[1].set_ylim(bottom=0)
        ax[1].legend(fontsize=8)
        ax[1].set_title("every snapshot", fontsize=10)
    fig.suptitle(r"residual angle between image and kernel of $P = d\varphi\, d\rho$", fontsize=11)
    fig.tight_layout()
    return fig


def colormap(n: int) -> list:
    from matplotlib import colormaps

    return [colormaps["viridis"](x) for x in np.linspace(0.0, 0.9, max(n, 1))]


def plot_rollout(t: np.ndarray, q_true: np.ndarray, q_pred: np.ndarray, title: str = "") -> Figure:
    """Decoded latent rollout against the ground truth (T, n): the three observed pendulum coordinates [rad] (the
    pendulum block's chart) and three observed mesh coordinates [m] (the rotated mesh block)."""
    fig = Figure(figsize=(10, 3.4))
    ax = fig.subplots(1, 2)
    for k in range(3):
        ax[0].plot(t, q_true[:, k], color=PEND_COLORS[k], lw=1.5, label=f"$q_{{{k + 1}}}$")
        ax[0].plot(t, q_pred[:, k], color=PEND_COLORS[k], lw=1.2, ls="--")
    for k in range(3, 6):
        ax[1].plot(t, q_true[:, k], color=f"C{k}", lw=1.5, label=f"$q_{{{k + 1}}}$")
        ax[1].plot(t, q_pred[:, k], color=f"C{k}", lw=1.2, ls="--")
    ax[0].set_title("pendulum block", fontsize=10)
    ax[1].set_title("three mesh coordinates", fontsize=10)
    ax[0].set_ylabel("observed coordinate [rad]")
    ax[1].set_ylabel("observed coordinate [m]")
    for a in ax:
        a.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    suffix = "solid: truth, dashed: RO-LNN"
    return finish_time_axes(fig, ax, f"{title} ({suffix})" if title else suffix)


CONTROLLER_STYLE = {
    "rolnn": ("RO-LNN", "#1f77b4"),
    "pd": ("model-free PD", "#2ca02c"),
    "hybrid": ("hybrid RO-LNN", "#e377c2"),
    "rolnn_designed": ("RO-LNN, designed gains", "#17becf"),
    "rolnn_paper_gains": ("RO-LNN, paper gains", "#17becf"),
}
"""The one table of controller names -> (label, colour), for every system's figures and tables: the package's
controllers here, a system's own registered from its folder (:func:`register_style`)."""


def register_style(name: str, label: str, color: str) -> None:
    """Add a system's controller to :data:`CONTROLLER_STYLE` (a name taken with another style is an error)."""
    old = CONTROLLER_STYLE.get(name)
    if old is not None and old != (label, color):
        raise ValueError(f"controller style {name!r} is taken: {old}")
    CONTROLLER_STYLE[name] = (label, color)


def controller_label(name: str, overrides: dict[str, str] | None = None) -> str:
    """The reader's name of a controller of :data:`CONTROLLER_STYLE` (the name itself if it has none); a chapter's
    ``overrides`` say more where a name means something particular there (the puppet's ``rolnn`` uses the
    designed gains)."""
    if overrides and name in overrides:
        return overrides[name]
    return CONTROLLER_STYLE.get(name, (name, None))[0]


DIVERGED_RULE = ("a diverged run counts as an infinite error from its divergence on, in the curves as in the "
                 "claims: the median (line) and quartiles (band) are over all runs and leave the plot once more than "
                 "half (a quarter) of the runs diverged")
"""The one rule for diverged runs, shared by the error figures and the claims (which take the median with inf)."""


def plot_error_bands(t: np.ndarray, errors: dict[str, np.ndarray], title: str,
                     ylabel: str = r"$\|q - q_d\|$ [rad; m]",
                     log: bool = True, labels: dict[str, str] | None = None, dashed: tuple[str, ...] = ()) -> Figure:
    """Median (line) and quartiles (band) over trials of an error (n_trials, T) per controller, by
    :data:`DIVERGED_RULE` (a NaN, a diverged run, counts as +inf; the count is in the legend). ``labels``
    replaces a key's legend label (default :data:`CONTROLLER_STYLE`); keys in ``dashed`` are drawn dashed, so that
    a curve on top of another stays visible."""
    fig = Figure(figsize=(7, 3.8))
    ax = fig.subplots()
    for name, e in errors.items():
        label, color = CONTROLLER_STYLE.get(name, (name, None))
        label = (labels or {}).get(name, label)
        e = np.where(np.isnan(e), np.inf, np.asarray(e, dtype=float))
        n_div = int((~np.isfinite(e)).any(axis=1).sum())
        q25, q50, q75 = np.percentile(e, [25, 50, 75], axis=0, method="nearest")
        extra = f" ({n_div} of {len(e)} diverged)" if n_div else ""
        ax.plot(t, np.where(np.isfinite(q50), q50, np.nan), color=color, lw=1.8, ls="--" if name in dashed else "-",
                label=label + extra)
        band = np.isfinite(q75)
        ax.fill_between(t, np.where(band, q25, np.nan), np.where(band, q75, np.nan), color=color, alpha=0.2, lw=0)
    if log:
        ax.set_yscale("log")
        _log_floor(ax, errors)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    return fig


def _log_floor(ax, errors: dict[str, np.ndarray]) -> None:
    """Start a log axis where the data start (their 1st percentile of positive values), not at the 1e-16 of an
    error that begins at exactly 0."""
    vals = np.concatenate([np.asarray(e)[np.isfinite(e) & (np.asarray(e) > 0)] for e in errors.values()] or [[1.0]])
    if vals.size:
        lo, hi = np.percentile(vals, 1), vals.max()
        if lo > 0 and hi > lo:
            ax.set_ylim(lo / 2, hi * 2)


def plot_closed_loop_diagram() -> Figure:
    """Paper Fig. closedloop: the RO-LNN control loop. The autoencoder maps are blue, the latent LNN sits in a
    brown box, and the latent torque is lifted through the encoder pullback d rho^T to the full system."""
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    fig = Figure(figsize=(10, 4.2))
    ax = fig.subplots()
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 4.2)
    ax.axis("off")
    blue, brown = "#1f77b4", "#8c564b"

    def box(x, y, w, h, text, color, fill=0.12, fontsize=9):
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.05", ec=color, fc=color, alpha=fill, lw=0))
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.05", ec=color, fc="none", lw=1.6))
        ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=fontsize)

    def arrow(p0, p1, text="", off=(0, 0.12)):
        ax.add_patch(FancyArrowPatch(p0, p1, arrowstyle="-|>", mutation_scale=12, lw=1.2, color="0.2"))
        if text:
            ax.text((p0[0] + p1[0]) / 2 + off[0], (p0[1] + p1[1]) / 2 + off[1], text, ha="center", fontsize=8)

    box(0.1, 2.9, 1.6, 0.8, "reference\n$q_d, \\dot q_d, \\ddot q_d$", "0.4")
    box(2.3, 2.9, 1.7, 0.8, "encoder $\\rho$, $d\\rho$, $d^2\\rho$\n$z_d, \\dot z_d, \\ddot z_d$", blue)
    ax.add_patch(FancyBboxPatch((4.5, 2.35), 2.6, 1.75, boxstyle="round,pad=0.05", ec=brown, fc=brown, alpha=0.08))
    ax.add_patch(FancyBboxPatch((4.5, 2.35), 2.6, 1.75, boxstyle="round,pad=0.05", ec=brown, fc="none", lw=1.8))
    ax.text(5.8, 3.92, "latent LNN", color=brown, ha="center", fontsize=9, weight="bold")
    ax.text(5.8, 3.2, "$\\tau_z = M_\\theta\\ddot z_d + (C_\\theta + D_\\theta)\\dot z_d + g_\\theta$\n"
            "$\\; - K_p (z - z_d) - K_d (\\dot z - \\dot z_d)$", ha="center", va="center", fontsize=9)
    ax.text(5.8, 2.6, "$M_\\theta, D_\\theta$: SPD networks", ha="center", fontsize=7, color=brown)
    box(7.6, 2.9, 2.2, 0.8, "lift through the encoder\n$\\tau = d\\rho(q)^T \\tau_z$", blue)
    box(7.6, 0.5, 2.2, 0.9, "system (MuJoCo)\n$M\\ddot q + (C + D)\\dot q + g = \\tau$", "0.3")
    box(4.5, 0.5, 2.6, 0.9, "encoder $\\rho$, $d\\rho$\n$z = \\rho(q)$, $\\dot z = d\\rho\\,\\dot q$", blue)
    arrow((1.8, 3.3), (2.25, 3.3))
    arrow((4.05, 3.3), (4.45, 3.3), "$z_d$")
    arrow((7.15, 3.3), (7.55, 3.3), "$\\tau_z$")
    arrow((8.7, 2.85), (8.7, 1.45), "$\\tau$", off=(0.2, 0))
    arrow((7.55, 0.95), (7.15, 0.95), "$q, \\dot q$")
    arrow((5.8, 1.45), (5.8, 2.3), "$z, \\dot z, d\\rho$", off=(0.55, 0))
    ax.text(0.2, 0.9, "blue: autoencoder maps\nbrown: latent Lagrangian model\nz: the latent coordinates;\n"
            "the torque is computed in latent space", fontsize=8, color="0.3", va="center")
    ax.set_title("RO-LNN-based control loop")
    return fig


def plot_submersion_angles(alpha_deg: float = 60.0) -> Figure:
    """Paper Fig. submersion_angles: a velocity split by the learned projection P (image H, kernel V, angle
    alpha) and by the M-orthogonal P_perp (kernel orthogonal to H); the residual angle is 90 deg - alpha.
    Drawn in M^(1/2)-coordinates, where the M-inner product is the Euclidean one."""
    fig = Figure(figsize=(5.6, 4.4))
    ax = fig.subplots()
    a = np.radians(alpha_deg)
    h = np.array([1.0, 0.0])  # im P = im P_perp
    v_learned = np.array([np.cos(a), np.sin(a)])  # ker P
    v_perp = np.array([0.0, 1.0])  # ker P_perp
    qd = np.array([1.3, 1.1])
    # oblique decomposition qd = c1 h + c2 v_learned
    c = np.linalg.solve(np.stack([h, v_learned], axis=1), qd)
    for vec, col, lab in ((2.0 * h, "#1f77b4", r"$\mathcal{H}_q = \mathrm{im}\,P$"),
                          (1.6 * v_learned, "#ff7f0e", r"$\mathcal{V}_q = \ker P$ (learned)"),
                          (1.6 * v_perp, "0.4", r"$\ker P_\perp = \mathcal{H}_q^{\perp_M}$")):
        ax.plot([0, vec[0]], [0, vec[1]], color=col, lw=2 if col != "0.4" else 1.2, ls="-" if col != "0.4" else "--",
                label=lab)
    ax.annotate("", xy=qd, xytext=(0, 0), arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.6})
    ax.text(qd[0] + 0.04, qd[1] + 0.04, r"$\dot q$")
    ax.plot([qd[0], c[0] * h[0]], [qd[1], c[0] * h[1]], ":", color="#ff7f0e")
    ax.plot([qd[0], qd[0]], [qd[1], 0], ":", color="0.4")
    ax.plot(c[0], 0, "o", color="#1f77b4", ms=5)
    ax.text(c[0], -0.12, r"$P\dot q$", ha="center", color="#1f77b4")
    ax.plot(qd[0], 0, "o", color="0.4", ms=5)
    ax.text(qd[0] + 0.02, -0.12, r"$P_\perp\dot q$", color="0.4")
    arc = np.linspace(a, np.pi / 2, 30)
    ax.plot(0.5 * np.cos(arc), 0.5 * np.sin(arc), color="#d62728", lw=1.5)
    ax.text(0.18, 0.6, r"$90^\circ - \alpha$", color="#d62728")
    arc2 = np.linspace(0, a, 30)
    ax.plot(0.3 * np.cos(arc2), 0.3 * np.sin(arc2), color="#ff7f0e", lw=1)
    ax.text(0.33, 0.12, r"$\alpha$", color="#ff7f0e")
    ax.set_aspect("equal")
    ax.set_xlim(-0.2, 2.1)
    ax.set_ylim(-0.25, 1.8)
    ax.axis("off")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("learned vs M-orthogonal projection", fontsize=10)
    fig.tight_layout()
    return fig


def plot_iss(meas: dict, title: str = "") -> Figure:
    """Thm. latentISS measured: |x(t)| of the latent error against the ISS tube (left), and the
    disturbances |Delta_theta|, |Delta_perp|, |Delta| over time (right)."""
    fig = Figure(figsize=(10, 3.6))
    ax = fig.subplots(1, 2)
    ax[0].plot(meas["t"], meas["x_norm"], color="#1f77b4", label=r"$\|\check x(t)\|$")
    if "tube" in meas:
        ax[0].plot(meas["t"], meas["tube"], color="k", ls="--",
                   label=r"$c e^{-(1-\xi)\lambda t}\|\check x(0)\| + \gamma\|\check\Delta\|_\infty$")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("t [s]")
    ax[0].legend(fontsize=7)
    ax[0].set_title("latent error and the ISS bound")
    for key, label, color in (("delta_theta", r"$\|\check\Delta_\theta\|$", "#ff7f0e"),
                              ("delta_perp", r"$\|\check\Delta_\perp\|$", "#2ca02c"),
                              ("delta", r"$\|\check\Delta\|$", "k")):
        ax[1].plot(meas["t"], meas[key], color=color, lw=1.2, label=label)
    ax[1].set_yscale("log")
    ax[1].set_xlabel("t [s]")
    ax[1].legend(fontsize=7)
    ax[1].set_title("disturbances along the run")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_images(images: list[np.ndarray], titles: list[str]) -> Figure:
    """Rendered frames side by side (e.g. the puppet scene in place of paper Fig. monkey:setting)."""
    fig = Figure(figsize=(2.6 * len(images), 3.0))
    axes = fig.subplots(1, len(images), squeeze=False)[0]
    for a, img, title in zip(axes, images, titles, strict=True):
        a.imshow(img)
        a.set_title(title, fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    return fig


def plot_parameter_norms(log: list[dict]) -> Figure:
    """|theta| of each latent network against the epoch (the ``norm_*`` entries of a training log)."""
    keys = [k for k in ("norm_potential", "norm_mass", "norm_damping", "norm_actuation") if k in log[0]]
    if not keys:
        raise ValueError("the training log has no norm_* entries (runs before the norms were logged)")
    fig = Figure(figsize=(6.5, 3.2))
    ax = fig.subplots()
    epochs = np.array([e["epoch"] for e in log])
    for k in keys:
        ax.plot(epochs, [e[k] for e in log], label=k.removeprefix("norm_"))
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("|theta| of the network")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_angle_over_epochs(curves: dict[str, dict[int, float]], title: str = "") -> Figure:
    """Median residual angle 90 deg - alpha [deg] against the epoch, one curve per named run ({epoch: median})."""
    fig = Figure(figsize=(7, 3.2))
    ax = fig.subplots()
    cmap = colormap(len(curves))
    for i, (name, curve) in enumerate(curves.items()):
        e = np.array(sorted(curve))
        ax.plot(e, [curve[k] for k in e], "o-", ms=3, color=cmap[i], label=name)
    ax.set_xlabel("epoch")
    ax.set_ylabel(r"median $90^\circ - \alpha$ [deg]")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    return fig
