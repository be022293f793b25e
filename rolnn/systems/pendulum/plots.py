"""The pendulum chapters' figures: one function per figure, each returns a matplotlib ``Figure``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from rolnn.plotting import CONTROLLER_STYLE, PEND_COLORS, finish_time_axes
from rolnn.systems.base import Trajectory
from rolnn.systems.pendulum.config import MESH_EDGES

if TYPE_CHECKING:
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

if TYPE_CHECKING:
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

KIND_COLORS = {"unforced": "#7f7f7f", "regulation": "#ff7f0e", "tracking": "#9467bd"}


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


def plot_pendulum_sketch(system: AugmentedPendulum, q_pend: np.ndarray | None = None) -> Figure:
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
    """One run in augmented coordinates (pendulum angles [rad], mesh displacements [mm]) and observed ones (the
    pendulum block's chart in colour, the rotated mesh block in grey)."""
    if traj.q_aug is None:
        raise ValueError("plot_trajectory needs the augmented coordinates of the run (traj.q_aug)")
    fig = Figure(figsize=(10, 3.4))
    ax = fig.subplots(1, 3)
    for k in range(3):
        ax[0].plot(traj.t, traj.q_aug[:, k], color=PEND_COLORS[k], label=f"$q_{{pend,{k + 1}}}$")
    ax[0].set_ylabel("pendulum angle [rad]")
    ax[0].set_title("pendulum (augmented)", fontsize=10)
    ax[0].legend(fontsize=8)
    ax[1].plot(traj.t, 1e3 * traj.q_aug[:, 3:], lw=0.8)
    ax[1].set_ylabel("mesh displacement [mm]")
    ax[1].set_title("mesh, 12 DoFs (augmented)", fontsize=10)
    ax[2].plot(traj.t, traj.q[:, 3:], lw=0.6, color="0.6")
    for k in range(3):
        ax[2].plot(traj.t, traj.q[:, k], color=PEND_COLORS[k], lw=1.2)
    ax[2].set_ylabel("observed coordinate [rad; m]")
    ax[2].set_title("observed $q = h(q_{aug})$ (grey: mesh)", fontsize=10)
    return finish_time_axes(fig, ax, title)


def plot_energy_balance(balances: dict[str, dict], ) -> Figure:
    """E(t) - E(0) against work - dissipated energy [J] for a few runs (one panel each; one legend below)."""
    fig = Figure(figsize=(3.4 * len(balances), 3.4))
    axes = np.atleast_1d(fig.subplots(1, len(balances)))
    for ax, (name, b) in zip(axes, balances.items(), strict=True):
        ax.plot(b["t"], b["energy"] - b["energy"][0], color="k", lw=2, label="$E(t) - E(0)$")
        ax.plot(b["t"], b["work"] - b["dissipated"], color="C1", ls="--", lw=1.5, label="work $-$ dissipated")
        ax.plot(b["t"], -b["dissipated"], color="C0", lw=0.8, label="$-\\int \\dot q^T D \\dot q\\, dt$")
        ax.set_title(f"{name} (defect {b['defect']:.1e})", fontsize=10)
        ax.set_xlabel("t [s]")
    axes[0].set_ylabel("energy [J]")
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8, loc="lower center", ncol=3, frameon=False)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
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


def plot_dataset(system: AugmentedPendulum, kind: np.ndarray, q_aug: np.ndarray) -> Figure:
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
        ax[k].set_ylabel(f"$q_{{pend,{k + 1}}}$ [rad]")
    handles, names = ax[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8, loc="lower center", ncol=min(len(names), 5), frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return fig


def plot_task_space_tracking(reference: np.ndarray, projected: np.ndarray | None, paths: dict[str, np.ndarray],
                             t: np.ndarray, mesh: dict[str, np.ndarray]) -> Figure:
    """Paper Fig. bd_pend:ns_dof_tracking. Left: task-space reference (dashed black), projected reference
    (dashed purple) and the controllers' end-effector paths. Right: a mesh DoF over time."""
    fig = Figure(figsize=(10, 4.8))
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
    ax[0].set_title("end-effector path", fontsize=9)
    styles = {"reference": ("k", "--"), "projected reference": ("0.5", "--"),
              "RO-LNN on the submanifold": ("#9ecae1", "-")}
    for name, v in mesh.items():
        label, color = CONTROLLER_STYLE.get(name, (name, None))
        color, ls = styles.get(name, (color, "-"))
        ax[1].plot(t[: len(v)], 1e3 * v, color=color, ls=ls, lw=1.2, label=label if name in CONTROLLER_STYLE else name)
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("mesh DoF $q_{ms,1}$ [mm]")
    ax[1].set_title("a mesh coordinate over time", fontsize=9)
    # legends below the panels, outside the data (each panel shows other curves)
    for a in ax:
        a.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)
    fig.tight_layout()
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


def plot_dynamics_by_epoch(dyn: dict[int, dict[str, float]], residual_deg: dict[int, float]) -> Figure:
    """The learned latent dynamics over training beside the fibres (the learning chapter): left, the latent gravity
    against the true one pulled back through the same embedding (norm ratio and cosine; 1 is right); right, the
    relative errors of the gravity acceleration M^-1 g, of the latent acceleration under the recorded forces and
    (where given) of the lifted feedforward on the tracking circles [%], with the median residual angle
    90 deg - alpha [deg] of the same snapshots."""
    epochs = np.array(sorted(dyn))
    fig = Figure(figsize=(11, 5.6), layout="constrained")
    ax, bx = fig.subplots(1, 2)
    ax.plot(epochs, [dyn[e]["gravity_norm_ratio"] for e in epochs], "o-", label="norm ratio |g| / |g_c|")
    ax.plot(epochs, [dyn[e]["gravity_cosine"] for e in epochs], "s-", label="cosine (g, g_c)")
    ax.axhline(1.0, color="0.5", lw=0.8, ls="--", label="the true system pulled back")
    ax.set_xlabel("epoch")
    ax.set_ylabel("median over test states")
    ax.set_title("latent gravity")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize=8)
    bx.plot(epochs, [100 * dyn[e]["gravity_acceleration_error"] for e in epochs], "o-",
            label="gravity acceleration M^-1 g")
    bx.plot(epochs, [100 * dyn[e]["acceleration_error"] for e in epochs], "s-",
            label="latent acceleration, recorded forces")
    if all("feedforward_error" in dyn[e] for e in epochs):
        bx.plot(epochs, [100 * dyn[e]["feedforward_error"] for e in epochs], "^-",
                label="lifted feedforward on the tracking circles")
    bx.set_xlabel("epoch")
    bx.set_ylabel("median relative error [%]")
    bx.set_title("errors against the pulled-back system")
    bx.set_ylim(bottom=0)
    cx = bx.twinx()
    common = [e for e in epochs if e in residual_deg]
    cx.plot(common, [residual_deg[e] for e in common], "k:", label="median residual angle 90 deg - alpha (right)")
    cx.set_ylabel("residual angle [deg]")
    cx.set_ylim(bottom=0)
    lines = bx.get_legend_handles_labels()
    more = cx.get_legend_handles_labels()
    bx.legend(lines[0] + more[0], lines[1] + more[1], loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize=8)
    return fig


def plot_recipe_study(curves: dict[str, dict[int, list[tuple[float, dict]]]],
                      title: str = "the recipe study on validation states") -> Figure:
    """The recipe study of issue 30 (``recipes_report.study_curves``): per change, over training minutes, the median
    gravity-acceleration error M^-1 g [%], the latent gravity's cosine to the true one pulled back, and the median
    residual angle [deg], on validation states; one thin line per seed, the median over seeds bold (at the
    snapshots every seed has: runs continued from a study task have its snapshots and then every 250 epochs)."""
    fig = Figure(figsize=(12, 5.2), layout="constrained")
    axes = fig.subplots(1, 3)
    panels = (("gravity_acceleration_error", 100.0, "error of M^-1 g [%]"),
              ("gravity_cosine", 1.0, "cosine of g to the true one"), ("angle_deg", 1.0, "residual angle [deg]"))
    colors = {c: f"C{i}" for i, c in enumerate(curves)}
    for ax, (key, scale, label) in zip(axes, panels, strict=True):
        for change, by_seed in curves.items():
            for pts in by_seed.values():
                ax.plot([m for m, _ in pts], [scale * d[key] for _, d in pts], color=colors[change], lw=0.7,
                        alpha=0.45)
            at = [{round(m, 6): d for m, d in pts} for pts in by_seed.values()]
            mins = sorted(set.intersection(*(set(a) for a in at)))
            vals = [float(np.median([scale * a[m][key] for a in at])) for m in mins]
            ax.plot(mins, vals, "o-", color=colors[change], lw=2, ms=4, label=f"{change} ({len(by_seed)} seeds)")
        ax.set_xlabel("training time [min of one core]")
        ax.set_ylabel(label)
    axes[0].set_ylim(bottom=0)
    axes[1].axhline(1.0, color="0.5", lw=0.8, ls="--")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.suptitle(f"{title} (median over seeds bold, each seed thin)", fontsize=10)
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    return fig


def animate_pendulum(system: AugmentedPendulum, t: np.ndarray, runs: dict[str, np.ndarray],
                     reference: np.ndarray | None = None, tip_reference: np.ndarray | None = None,
                     fps: int = 12, max_frames: int = 90, title: str = "") -> bytes:
    """A GIF (bytes) of closed-loop runs side by side, one panel per controller: the three links at each frame
    (``runs[name]``: augmented pendulum angles (T, 3) on the time grid ``t``; a shorter array is a diverged run,
    its panel freezes), the set-point posture ``reference`` (T, 3) as a grey ghost and the tip reference
    ``tip_reference`` (T, 2) as a dashed path with the current target; plays at real time up to ``max_frames``
    frames. Drawn by matplotlib (no OpenGL needed)."""
    import tempfile

    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    t = np.asarray(t, dtype=float)
    if not runs:
        raise ValueError("animate_pendulum needs at least one run")
    n = len(runs)
    frames = np.unique(np.linspace(0, t.size - 1, int(min(max_frames, max(2, t[-1] * fps)))).round().astype(int))
    fig = Figure(figsize=(2.6 * n, 3.0))
    FigureCanvasAgg(fig)  # a canvas to draw the frames on; no backend is chosen
    axes = np.atleast_1d(fig.subplots(1, n))
    reach = float(np.sum(system.link_lengths)) * 1.05
    artists = []
    for a, (name, q) in zip(axes, runs.items(), strict=True):
        label, color = CONTROLLER_STYLE.get(name, (name, None))
        a.set_xlim(-reach, reach)
        a.set_ylim(-reach, 0.35 * reach)
        a.set_aspect("equal")
        a.set_xticks([])
        a.set_yticks([])
        a.set_title(label + (" (diverged)" if len(q) < t.size else ""), fontsize=9)
        if tip_reference is not None:
            a.plot(tip_reference[:, 0], tip_reference[:, 1], "k--", lw=0.8)
        ghost, = a.plot([], [], "-o", color="0.75", lw=3, ms=3)
        arm, = a.plot([], [], "-o", color=color, lw=3, ms=4)
        target, = a.plot([], [], "kx", ms=7)
        artists.append((np.asarray(q), ghost, arm, target))
    clock = fig.text(0.5, 0.02, "", ha="center", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.94 if title else 1))

    def draw(k: int) -> list:
        out = []
        for q, ghost, arm, target in artists:
            if len(q):
                p = system.joint_positions(q[min(k, len(q) - 1)])
                arm.set_data(p[:, 0], p[:, 1])
            if reference is not None:
                g = system.joint_positions(reference[k])
                ghost.set_data(g[:, 0], g[:, 1])
            if tip_reference is not None:
                target.set_data([tip_reference[k, 0]], [tip_reference[k, 1]])
            out += [ghost, arm, target]
        clock.set_text(f"t = {t[k]:.1f} s")
        return [*out, clock]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/anim.gif"
        anim.save(path, writer=PillowWriter(fps=fps), dpi=100)
        with open(path, "rb") as f:
            return f.read()
