"""Figures of the book: one function per figure, each returns a matplotlib ``Figure``.

No backend is chosen here; :func:`save_figure` is the one place that writes figures to disk.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from rolnn.config import MESH_EDGES
from rolnn.paths import figures_dir
from rolnn.systems.base import Trajectory

PEND_COLORS = ("#1f77b4", "#2ca02c", "#d62728")
KIND_COLORS = {"unforced": "#7f7f7f", "regulation": "#ff7f0e", "tracking": "#9467bd"}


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
    return path.with_suffix(f".{formats[0]}")


def _zigzag(p0: np.ndarray, p1: np.ndarray, n: int = 8, width: float = 0.03) -> np.ndarray:
    """Points of a spring drawn as a zigzag from p0 to p1, (2 n + 2, 2)."""
    d = p1 - p0
    length = np.linalg.norm(d)
    u = d / length
    normal = np.array([-u[1], u[0]])
    s = np.linspace(0.15, 0.85, 2 * n)
    offs = width * np.where(np.arange(2 * n) % 2 == 0, 1.0, -1.0)
    pts = p0 + np.outer(s * length, u) + np.outer(offs, normal)
    return np.vstack([p0, pts, p1])


def _finish_time_axes(fig: Figure, axes, title: str = "") -> Figure:
    """Label the time axes, add an optional title, lay out."""
    for a in np.atleast_1d(axes):
        a.set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_pendulum_sketch(system: object, q_pend: np.ndarray | None = None) -> Figure:
    """Paper Fig. sketch_bd_pend, drawn from the model's geometry: the 3-link pendulum (x-z plane)
    and the decoupled 2 x 3 mass-spring-damper mesh (horizontal x-y plane, top view)."""
    q_pend = np.array([0.6, 0.5, 0.4]) if q_pend is None else np.asarray(q_pend, dtype=float)
    fig = Figure(figsize=(10, 4.6))
    ax_p, ax_m = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.1, 1.0]})

    pts = system.joint_positions(q_pend)
    ax_p.axhline(0.0, color="k", lw=0.6, ls=":")
    ax_p.plot([-0.25, 0.25], [0.0, 0.0], color="k", lw=3)
    theta = np.cumsum(q_pend)
    for k in range(3):
        ax_p.plot(pts[k:k + 2, 0], pts[k:k + 2, 1], color=PEND_COLORS[k], lw=6, solid_capstyle="round")
        # vertical dashed reference and the relative angle arc
        prev = theta[k - 1] if k else 0.0
        ax_p.plot([pts[k, 0], pts[k, 0] + 0.35 * np.sin(prev)], [pts[k, 1], pts[k, 1] - 0.35 * np.cos(prev)],
                  color="0.5", lw=0.8, ls="--")
        arc = np.linspace(prev, theta[k], 30)
        ax_p.plot(pts[k, 0] + 0.28 * np.sin(arc), pts[k, 1] - 0.28 * np.cos(arc), color=PEND_COLORS[k], lw=1)
        mid = 0.5 * (prev + theta[k])
        ax_p.text(pts[k, 0] + 0.36 * np.sin(mid), pts[k, 1] - 0.36 * np.cos(mid), f"$q_{k + 1}$",
                  color=PEND_COLORS[k], ha="center", va="center")
        c = 0.5 * (pts[k] + pts[k + 1])
        label = f"$l_{k + 1}$={system.link_lengths[k]:g} m\n$m_{k + 1}$={system.link_masses[k]:g} kg"
        ax_p.text(c[0] + 0.08, c[1], label, fontsize=7, color=PEND_COLORS[k])
    ax_p.plot(pts[:3, 0], pts[:3, 1], "o", color="k", ms=6)
    ax_p.plot(pts[3, 0], pts[3, 1], "s", color="k", ms=6)
    ax_p.annotate("", xy=(-0.5, -0.6), xytext=(-0.5, -0.15), arrowprops={"arrowstyle": "->", "color": "0.4"})
    ax_p.text(-0.45, -0.45, "$g$", color="0.4")
    reach = float(np.sum(system.link_lengths))
    ax_p.set_xlim(-0.6 * reach, 1.05 * reach)
    ax_p.set_ylim(-1.05 * reach, 0.4)
    ax_p.set_aspect("equal")
    ax_p.set_xlabel("x [m]")
    ax_p.set_ylabel("z [m]")
    ax_p.set_title("3-link pendulum (vertical plane)")

    rest = system.mesh_rest
    span = rest.max(axis=0) - rest.min(axis=0)
    pad = 0.18
    centre = rest.mean(axis=0)
    for i, j in MESH_EDGES:
        z = _zigzag(rest[i], rest[j])
        ax_m.plot(z[:, 0], z[:, 1], color="0.3", lw=1)
    for p in rest:
        anchor = p + pad * np.sign(p - centre + 1e-9) * np.array([0.6, 1.0])
        z = _zigzag(p, anchor, n=5, width=0.015)
        ax_m.plot(z[:, 0], z[:, 1], color="0.6", lw=0.8)
        ax_m.plot(*anchor, marker="x", color="0.3", ms=6)
        ax_m.add_patch(Circle(tuple(p), 0.035, color="0.45", zorder=3))
    for i, p in enumerate(rest):
        ax_m.text(p[0], p[1], f"{i}", ha="center", va="center", fontsize=7, color="w", zorder=4)
    prm = system.params
    ax_m.text(rest[:, 0].min() - 0.1, rest[:, 1].min() - 0.33,
              f"6 masses x {prm.mesh_mass:g} kg, (x, y) each = 12 DoFs\n"
              f"anchor springs {prm.mesh_anchor_stiffness:g} N/m, couplings {prm.mesh_coupling_stiffness:g} N/m,"
              f" damping {prm.mesh_damping:g} N s/m", fontsize=7)
    ax_m.set_xlim(rest[:, 0].min() - pad - 0.15, rest[:, 0].max() + pad + 0.15)
    ax_m.set_ylim(rest[:, 1].min() - pad - 0.2, rest[:, 1].max() + pad + 0.1)
    ax_m.set_aspect("equal")
    ax_m.set_xticks([])
    ax_m.set_yticks([])
    ax_m.set_title(f"mesh, top view ({span[0]:g} m x {span[1]:g} m)")
    fig.suptitle("Augmented pendulum: $q_{aug} = (q_{pend}, q_{ms})$, observed through $q = h(q_{aug})$")
    fig.tight_layout()
    return fig


def plot_trajectory(traj: Trajectory, title: str = "") -> Figure:
    """One run in augmented coordinates (pendulum angles, mesh displacements) and observed ones."""
    if traj.q_aug is None:
        raise ValueError("plot_trajectory needs the augmented coordinates of the run (traj.q_aug)")
    fig = Figure(figsize=(11, 3.2))
    ax = fig.subplots(1, 3)
    for k in range(3):
        ax[0].plot(traj.t, traj.q_aug[:, k], color=PEND_COLORS[k], label=f"$q_{{pend,{k + 1}}}$")
    ax[0].set_ylabel("[rad]")
    ax[0].set_title("pendulum DoFs (augmented)")
    ax[0].legend(fontsize=7)
    ax[1].plot(traj.t, 1e3 * traj.q_aug[:, 3:], lw=0.8)
    ax[1].set_ylabel("[mm]")
    ax[1].set_title("mesh DoFs (augmented)")
    ax[2].plot(traj.t, traj.q[:, 3:], lw=0.6, color="0.6")
    for k in range(3):
        ax[2].plot(traj.t, traj.q[:, k], color=PEND_COLORS[k], lw=1.2)
    ax[2].set_title("observed $q = h(q_{aug})$ (grey: mesh block)")
    return _finish_time_axes(fig, ax, title)


def plot_energy_balance(balances: dict[str, dict], ) -> Figure:
    """E(t) - E(0) against work - dissipated energy for a few runs (one panel each)."""
    fig = Figure(figsize=(4.0 * len(balances), 3.2))
    axes = np.atleast_1d(fig.subplots(1, len(balances)))
    for ax, (name, b) in zip(axes, balances.items(), strict=True):
        ax.plot(b["t"], b["energy"] - b["energy"][0], color="k", lw=2, label="$E(t) - E(0)$")
        ax.plot(b["t"], b["work"] - b["dissipated"], color="C1", ls="--", lw=1.5, label="work $-$ dissipated")
        ax.plot(b["t"], -b["dissipated"], color="C0", lw=0.8, label="$-\\int \\dot q^T D \\dot q\\, dt$")
        ax.set_title(f"{name} (defect {b['defect']:.1e})")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("[J]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_amplitudes(kind: np.ndarray, q_aug: np.ndarray) -> Figure:
    """Per-run peak pendulum angle against peak mesh displacement (the reducibility argument)."""
    fig = Figure(figsize=(5.5, 3.6))
    ax = fig.subplots()
    pend = np.abs(q_aug[:, :, :3]).max(axis=(1, 2))
    mesh = np.abs(q_aug[:, :, 3:]).max(axis=(1, 2))
    for k, color in KIND_COLORS.items():
        m = np.asarray(kind) == k
        if m.any():
            ax.scatter(pend[m], 1e3 * mesh[m], color=color, label=k, s=25)
    ax.set_yscale("log")
    ax.set_xlabel("peak |pendulum angle| [rad]")
    ax.set_ylabel("peak |mesh displacement| [mm]")
    ax.set_title("pendulum amplitudes dominate the mesh")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_dataset(system: object, kind: np.ndarray, q_aug: np.ndarray) -> Figure:
    """Overview of a data set: end-effector paths per kind of run."""
    kinds = [k for k in KIND_COLORS if np.any(np.asarray(kind) == k)]
    fig = Figure(figsize=(3.6 * len(kinds), 3.6))
    axes = np.atleast_1d(fig.subplots(1, len(kinds), sharex=True, sharey=True))
    for ax, k in zip(axes, kinds, strict=True):
        for i in np.flatnonzero(np.asarray(kind) == k):
            ee = system.end_effector(q_aug[i, :, :3])
            ax.plot(ee[:, 0], ee[:, 1], lw=0.7)
            ax.plot(ee[0, 0], ee[0, 1], "k.", ms=4)
        ax.plot(0, 0, "ks", ms=5)
        ax.set_title(f"{k} ({int(np.sum(np.asarray(kind) == k))} runs)")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("z [m]")
    fig.suptitle("end-effector paths of the data set")
    fig.tight_layout()
    return fig


LOSS_TERMS = {"ae": r"$\ell_{AE}$", "lnn_latent": r"$\ell_{LNN,d}$", "lnn_full": r"$\ell_{LNN,n}$",
              "weight_decay": r"$w\|\theta\|^2$", "total": "total"}


def plot_loss_curves(log: list[dict]) -> Figure:
    """Each term of eq. loss_RO_LNN against the epoch (log scale)."""
    fig = Figure(figsize=(6.5, 3.8))
    ax = fig.subplots()
    epochs = np.array([e["epoch"] for e in log])
    for key, label in LOSS_TERMS.items():
        vals = np.array([e[key] for e in log])
        ax.plot(epochs, vals, label=label, lw=2 if key == "total" else 1.2, color="k" if key == "total" else None)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (mean over windows)")
    ax.set_title("training loss of the RO-LNN, eq. loss_RO_LNN")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_angle_histograms(angles: dict[int, np.ndarray] | dict[str, np.ndarray]) -> Figure:
    """Paper Fig. bd_pend:projection_vs_ns_angle_histogram: residual angle 90 deg - alpha per epoch (int keys,
    labelled "epoch e") or per named model (str keys, in the given order); alpha in rad, (N,) each."""
    fig = Figure(figsize=(7, 3.8))
    ax = fig.subplots()
    res = {e: 90.0 - np.degrees(a) for e, a in angles.items()}
    hi = max(float(np.percentile(np.concatenate(list(res.values())), 99.5)), 1.0)
    bins = np.linspace(0.0, hi, 50)
    cmap = _cmap(len(res))
    items = sorted(res.items()) if all(isinstance(k, int) for k in res) else list(res.items())
    for i, (key, r) in enumerate(items):
        name = f"epoch {key}" if isinstance(key, int) else str(key)
        ax.hist(r, bins=bins, histtype="step", lw=1.6, color=cmap[i], label=f"{name} (median {np.median(r):.2f} deg)")
    ax.set_xlabel(r"residual angle $90^\circ - \alpha$ [deg]")
    ax.set_ylabel("count")
    ax.set_title(r"Riemannian angle between image and kernel of $P = d\varphi\, d\rho$")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    return fig


def _cmap(n: int) -> list:
    from matplotlib import colormaps

    return [colormaps["viridis"](x) for x in np.linspace(0.0, 0.9, max(n, 1))]


def plot_rollout(t: np.ndarray, q_true: np.ndarray, q_pred: np.ndarray, title: str = "") -> Figure:
    """Decoded latent rollout against the ground truth: the three pendulum-block and three mesh-block coordinates."""
    fig = Figure(figsize=(10, 3.2))
    ax = fig.subplots(1, 2)
    for k in range(3):
        ax[0].plot(t, q_true[:, k], color=PEND_COLORS[k], lw=1.5)
        ax[0].plot(t, q_pred[:, k], color=PEND_COLORS[k], lw=1.2, ls="--")
    for k in range(3, 6):
        ax[1].plot(t, q_true[:, k], color=f"C{k}", lw=1.5)
        ax[1].plot(t, q_pred[:, k], color=f"C{k}", lw=1.2, ls="--")
    ax[0].set_title("observed pendulum coordinates (solid: truth, dashed: RO-LNN)")
    ax[1].set_title("three observed mesh coordinates")
    return _finish_time_axes(fig, ax, title)


CONTROLLER_STYLE = {
    "rolnn": ("RO-LNN", "#1f77b4"),
    "linear_intrusive": ("linear-intrusive", "#ff7f0e"),
    "pd": ("model-free PD", "#2ca02c"),
    "hybrid": ("hybrid RO-LNN", "#e377c2"),
    "rolnn_designed": ("RO-LNN, designed gains", "#17becf"),
}


def plot_error_bands(t: np.ndarray, errors: dict[str, np.ndarray], title: str, ylabel: str = r"$\|q - q_d\|$",
                     log: bool = True) -> Figure:
    """Median (line) and quartiles (band) over trials of an error (n_trials, T) per controller; diverged
    trials (NaN) are left out of the statistics and counted in the legend."""
    fig = Figure(figsize=(7, 3.8))
    ax = fig.subplots()
    for name, e in errors.items():
        label, color = CONTROLLER_STYLE.get(name, (name, None))
        ok = np.isfinite(e).all(axis=1)
        if not ok.any():
            ax.plot([], [], color=color, label=f"{label} (all {len(ok)} diverged)")
            continue
        q25, q50, q75 = np.percentile(e[ok], [25, 50, 75], axis=0)
        extra = f" ({int((~ok).sum())} of {len(ok)} diverged)" if (~ok).any() else ""
        ax.plot(t, q50, color=color, lw=1.8, label=label + extra)
        ax.fill_between(t, q25, q75, color=color, alpha=0.25, lw=0)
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


def plot_pendulum_dofs(t: np.ndarray, reference: np.ndarray, runs: dict[str, np.ndarray], title: str = "") -> Figure:
    """Paper Fig. bd_pend:regulation_pend_dofs: the three pendulum DoFs (augmented, rad) of each controller
    against the reference (dashed)."""
    fig = Figure(figsize=(10, 3.3))
    ax = fig.subplots(1, 3, sharex=True)
    for k in range(3):
        ax[k].plot(t, reference[:, k], "k--", lw=1.2, label="reference")
        for name, q in runs.items():
            label, color = CONTROLLER_STYLE.get(name, (name, None))
            ax[k].plot(t[: len(q)], q[:, k], color=color, lw=1.3, label=label)
        ax[k].set_title(f"$q_{{pend,{k + 1}}}$")
        ax[k].set_xlabel("t [s]")
    ax[0].set_ylabel("[rad]")
    ax[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_task_space_tracking(reference: np.ndarray, projected: np.ndarray | None, paths: dict[str, np.ndarray],
                             t: np.ndarray, mesh: dict[str, np.ndarray]) -> Figure:
    """Paper Fig. bd_pend:ns_dof_tracking. Left: task-space reference (dashed black), projected reference
    (dashed purple) and the controllers' end-effector paths. Right: a mesh DoF over time."""
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.3]})
    ax[0].plot(reference[:, 0], reference[:, 1], "k--", lw=1.5, label="reference")
    if projected is not None:
        ax[0].plot(projected[:, 0], projected[:, 1], ls="--", color="#7b2d8b", lw=1.2, label="projected reference")
    for name, p in paths.items():
        label, color = CONTROLLER_STYLE.get(name, (name, None))
        ax[0].plot(p[:, 0], p[:, 1], color=color, lw=1.1, label=label)
    ax[0].set_aspect("equal")
    ax[0].set_xlabel("x [m]")
    ax[0].set_ylabel("z [m]")
    ax[0].legend(fontsize=7)
    styles = {"reference": ("k", "--"), "projected reference": ("0.5", "--"),
              "RO-LNN on the submanifold": ("#9ecae1", "-")}
    for name, v in mesh.items():
        label, color = CONTROLLER_STYLE.get(name, (name, None))
        color, ls = styles.get(name, (color, "-"))
        ax[1].plot(t[: len(v)], 1e3 * v, color=color, ls=ls, lw=1.2, label=label if name in CONTROLLER_STYLE else name)
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("mesh DoF $q_{ms,1}$ [mm]")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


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
    ax.set_title("RO-LNN-based control loop (paper Fig. closedloop)")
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
    ax.set_title("learned vs M-orthogonal projection (paper Fig. submersion_angles)", fontsize=10)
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
    colors = _cmap(len(frames))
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


def plot_pullback_gain_spread(diagonal: np.ndarray, paper_kd: tuple[float, ...], designed_kd: np.ndarray) -> Figure:
    """App. gains: the spread over the data of each latent axis's entry (N, d) of the pullback d phi^T Kd d phi of
    a constant full-order gain (its diagonal), with the designed constant latent Kd (their medians) and the paper's
    latent Kd."""
    fig = Figure(figsize=(6.5, 3.6))
    ax = fig.subplots()
    d = diagonal.shape[1]
    ax.boxplot([diagonal[:, i] for i in range(d)], whis=(5, 95), showfliers=False)
    ax.plot(np.arange(1, d + 1), designed_kd, "o", color="#17becf", label="designed latent Kd (medians)")
    ax.plot(np.arange(1, d + 1), paper_kd, "s", color="#d62728", label="paper's latent Kd")
    ax.set_yscale("log")
    ax.set_xlabel("latent axis")
    ax.set_ylabel(r"$(d\varphi^T K_d\, d\varphi)_{ii}$")
    ax.set_title("pullback of the full-order Kd over the training data (App. gains)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    return fig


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
        axes[r, 0].set_ylabel(row_labels[r], fontsize=9)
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
        axes[r, 0].set_ylabel(row_labels[r], fontsize=9)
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
    return _finish_time_axes(fig, axes)


def plot_puppet_distances(t: np.ndarray, distances: dict[str, list[np.ndarray]], labels: dict[str, str],
                          ref_labels: list[str]) -> Figure:
    """Mean keypoint distance to the reference [mm] over time, one panel per reference, one line per
    controller (``distances[name]`` is a list of (T,) arrays, one per reference)."""
    n = len(ref_labels)
    fig = Figure(figsize=(9, 2.8))
    axes = fig.subplots(1, n, sharey=True, squeeze=False)[0]
    palette = {"rolnn": "#1f77b4", "rolnn_paper_gains": "#17becf", "zero": "#7f7f7f", "replay": "#2ca02c",
               "replay_miscalibrated": "#ff7f0e"}
    spare = iter(_cmap(len(distances)))
    colors = {name: palette.get(name) or next(spare) for name in distances}
    for r, a in enumerate(axes):
        for name, ds in distances.items():
            a.plot(t[: len(ds[r])], ds[r], color=colors[name], lw=1.3, label=labels.get(name, name))
        a.set_title(ref_labels[r], fontsize=9)
        a.set_ylim(bottom=0)
    axes[0].set_ylabel("mean keypoint distance [mm]")
    axes[-1].legend(fontsize=6, loc="upper right")
    return _finish_time_axes(fig, axes)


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


def plot_actuation_check(cos: np.ndarray, ratio: np.ndarray, start_labels: list[str], command_labels: list[str],
                         seconds: float) -> Figure:
    """The learned input model against the simulation (rolnn.puppet_experiments.actuation_check): per start
    (rows) and step command (columns) the cosine between the predicted and the true input effect on the
    keypoints after ``seconds`` (1: right direction, -1: opposite) and the magnitude ratio predicted / true
    (log scale); NaN cells (commands that do not move the puppet) are marked "no effect"."""
    cos, ratio = np.asarray(cos, dtype=float), np.asarray(ratio, dtype=float)
    if cos.shape != ratio.shape or cos.shape != (len(start_labels), len(command_labels)):
        raise ValueError(f"cos and ratio must be (starts, commands) = ({len(start_labels)}, {len(command_labels)}); "
                         f"got {cos.shape}, {ratio.shape}")
    fig = Figure(figsize=(9, 0.6 * len(start_labels) + 1.6))
    axes = fig.subplots(1, 2)
    panels = [(cos, "RdBu", -1.0, 1.0, "cosine (predicted, true)", "{:.2f}"),
              (np.log10(np.maximum(ratio, 1e-12)), "PuOr", -1.5, 1.5, "log10 |predicted| / |true|", "{:.1f}")]
    for a, (val, cmap, lo, hi, title, fmt) in zip(axes, panels, strict=True):
        im = a.imshow(val, cmap=cmap, vmin=lo, vmax=hi, aspect="auto")
        for (i, j), v in np.ndenumerate(val):
            a.text(j, i, "no effect" if np.isnan(v) else fmt.format(v), ha="center", va="center", fontsize=7)
        a.set_xticks(range(len(command_labels)), command_labels)
        a.set_yticks(range(len(start_labels)), start_labels if a is axes[0] else [""] * len(start_labels))
        a.set_title(title, fontsize=9)
        a.set_xlabel(f"step command (held {seconds:g} s)")
        fig.colorbar(im, ax=a, shrink=0.8)
    fig.tight_layout()
    return fig


def plot_prediction_check(t: np.ndarray, error_mm: np.ndarray, motion_mm: np.ndarray, labels: list[str]) -> Figure:
    """Open-loop prediction of new commands (rolnn.puppet_experiments.prediction_check): the model's error and
    the puppet's own motion from its start [mm] over time ``t`` (T,), one panel per command (arrays (C, T))."""
    t = np.asarray(t, dtype=float)
    error_mm, motion_mm = np.asarray(error_mm, dtype=float), np.asarray(motion_mm, dtype=float)
    n = len(labels)
    if error_mm.shape != motion_mm.shape or error_mm.shape != (n, t.size):
        raise ValueError(f"error_mm and motion_mm must be (commands, times) = ({n}, {t.size})")
    fig = Figure(figsize=(9, 2.6))
    axes = fig.subplots(1, n, sharey=True, squeeze=False)[0]
    for a, e, mo, lab in zip(axes, error_mm, motion_mm, labels, strict=True):
        a.plot(t, e, color="#1f77b4", lw=1.4, label="RO-LNN open-loop prediction error")
        a.plot(t, mo, "--", color="#7f7f7f", lw=1.2, label="motion of the puppet from its start")
        a.set_title(lab, fontsize=9)
        a.set_ylim(bottom=0)
    axes[0].set_ylabel("mean keypoint distance [mm]")
    axes[-1].legend(fontsize=6, loc="upper left")
    return _finish_time_axes(fig, axes)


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


def plot_orthogonality_sweep(coupling: np.ndarray, exact: np.ndarray, learned: np.ndarray,
                             ratio_to_pd: np.ndarray, lift_floor: np.ndarray, epochs: int) -> Figure:
    """DESIGN section 9, against the coupling (C,): the residual angle 90 deg - alpha (medians [deg]) of the exact
    Euclidean-orthogonal projection (exact, (C, 3) median, q25, q75) and of the learned one after ``epochs``
    (learned, (C, 3)); RO-LNN / PD median final regulation error (C,); the lift floor of the holding force (C,)."""
    fig = Figure(figsize=(7, 2.9))
    ax_a, ax_r, ax_f = fig.subplots(1, 3)
    for data, label, color, marker in ((exact, "Euclidean-orthogonal (exact)", "0.35", "s"),
                                       (learned, f"learned, {epochs} epochs", "#1f77b4", "o")):
        err = np.abs(data[:, 1:] - data[:, :1]).T
        ax_a.errorbar(coupling, data[:, 0], yerr=err, color=color, marker=marker, ms=4, capsize=2, label=label)
    ax_a.set_ylabel(r"residual $90^\circ - \alpha$ [deg]")
    ax_a.set_ylim(bottom=0.0)
    ax_r.plot(coupling, ratio_to_pd, "o-", color="#d62728", ms=4)
    ax_r.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax_r.set_ylabel("RO-LNN / PD final error")
    ax_f.plot(coupling, 100 * np.asarray(lift_floor), "o-", color="#2ca02c", ms=4)
    ax_f.set_ylabel("lift floor of g(q_d) [%]")
    ax_f.set_ylim(0.0, 100.0)
    ax_r.set_ylim(bottom=0.0)
    for ax in (ax_a, ax_r, ax_f):
        ax.set_xlabel("coupling")
        ax.grid(alpha=0.3)
    fig.legend(*ax_a.get_legend_handles_labels(), fontsize=8, loc="lower center", ncol=2, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return fig


def plot_angle_over_epochs(curves: dict[str, dict[int, float]], title: str = "") -> Figure:
    """Median residual angle 90 deg - alpha [deg] against the epoch, one curve per named run ({epoch: median})."""
    fig = Figure(figsize=(7, 3.2))
    ax = fig.subplots()
    cmap = _cmap(len(curves))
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
