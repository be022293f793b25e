"""The gains of the pendulum chapters (Sec. experiments:pendulum, App. gains): the paper's regulation and tracking
gains, the designed latent gains, the pullback of full-order gains, and what a gain holds at a set point (the
holding force and the set-point split).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rolnn.control import TabulatedReference, design_latent_gains, pullback_gains
from rolnn.core.model import ROLNN
from rolnn.evaluation import feedforward_error, lift_floor
from rolnn.systems.pendulum.config import (
    REG_LATENT_KD,
    REG_LATENT_KP,
    REG_PD_KD,
    REG_PD_KP,
    TRACK_LATENT_KD,
    TRACK_LATENT_KP,
    TRACK_PD_KD,
    TRACK_PD_KP,
)
from rolnn.systems.pendulum.mechanics import AugmentedPendulum


@dataclass(frozen=True)
class Gains:
    """Gains of one experiment (App. datasets-models-pendulum), all diagonals."""

    latent_kp: tuple[float, ...]
    latent_kd: tuple[float, ...]
    pd_kp: tuple[float, ...]
    pd_kd: tuple[float, ...]

    @property
    def intrusive_kp(self) -> tuple[float, ...]:
        return self.pd_kp[:3]

    @property
    def intrusive_kd(self) -> tuple[float, ...]:
        return self.pd_kd[:3]

    def for_space(self, space: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(Kp, Kd) for a controller whose gains live in ``space`` (its class's ``gain_space``): ``latent`` (d,),
        ``full`` (n,) or ``pendulum`` (the 3 pendulum angles of the linear-intrusive baseline)."""
        spaces = {"latent": (self.latent_kp, self.latent_kd), "full": (self.pd_kp, self.pd_kd),
                  "pendulum": (self.intrusive_kp, self.intrusive_kd)}
        if space not in spaces:
            raise ValueError(f"no gains of space {space!r} in an experiment's Gains; spaces: {', '.join(spaces)}")
        return spaces[space]


REGULATION_GAINS = Gains(REG_LATENT_KP, REG_LATENT_KD, REG_PD_KP, REG_PD_KD)


TRACKING_GAINS = Gains(TRACK_LATENT_KP, TRACK_LATENT_KD, TRACK_PD_KP, TRACK_PD_KD)


def _designed_gains(model: ROLNN, q_train: np.ndarray, n_samples: int, paper: Gains) -> Gains:
    """App. gains: latent Kd the diagonal of the median pullback of ``paper``'s full-order Kd over ``n_samples``
    evenly spaced training states q_train (..., n), Kp / Kd the ratio of ``paper``'s latent gains; the full-order
    PD gains stay ``paper``'s."""
    q = np.asarray(q_train).reshape(-1, np.asarray(q_train).shape[-1])
    sample = q[:: max(1, q.shape[0] // n_samples)]
    ratio = paper.latent_kp[0] / paper.latent_kd[0]
    kp, kd = design_latent_gains(model, sample, np.diag(paper.pd_kd), ratio)
    return Gains(tuple(float(x) for x in kp), tuple(float(x) for x in kd), paper.pd_kp, paper.pd_kd)


def designed_regulation_gains(model: ROLNN, q_train: np.ndarray, n_samples: int = 2000) -> Gains:
    """App. gains for regulation (:func:`_designed_gains` of the paper's regulation gains)."""
    return _designed_gains(model, q_train, n_samples, REGULATION_GAINS)


def designed_tracking_gains(model: ROLNN, q_train: np.ndarray, n_samples: int = 2000) -> Gains:
    """App. gains for tracking (:func:`_designed_gains` of the paper's tracking gains; Kp / Kd = 10)."""
    return _designed_gains(model, q_train, n_samples, TRACKING_GAINS)


def setpoint_split(errors: dict[str, np.ndarray], references: list[TabulatedReference], system: AugmentedPendulum,
                   q_train: np.ndarray) -> dict:
    """Which regulation set points lie inside the training data's per-joint range of pendulum angles (every joint's
    angle between the smallest and the largest the training runs reach; angles through the inverse observation map)
    and the median final error of each controller over the set points inside and outside (the paper's protocol
    draws q_d ~ U(-pi, pi) while its data start in [-pi/2, pi/2]: most set points lie outside). errors (trials, T)
    per controller, as the chapter's (a diverged run counts as infinite)."""
    angles = system.h_inv(np.asarray(q_train).reshape(-1, system.n))[:, :3]
    lo, hi = angles.min(axis=0), angles.max(axis=0)
    target = np.array([system.h_inv(ref.q[0])[:3] for ref in references])
    inside = np.all((target >= lo) & (target <= hi), axis=1)
    out: dict = {"joint_range_rad": {"low": lo.tolist(), "high": hi.tolist()}, "inside": inside.tolist(),
                 "n_inside": int(inside.sum()), "n_outside": int((~inside).sum()), "median_final": {}}
    for group, mask in (("inside", inside), ("outside", ~inside)):
        out["median_final"][group] = {name: (float(np.median(e[mask, -1])) if mask.any() else None)
                                      for name, e in errors.items()}
    return out


def pullback_gain_diagonals(model: ROLNN, q_train: np.ndarray, kd_full: tuple[float, ...], n_samples: int = 2000
                            ) -> tuple[np.ndarray, np.ndarray]:
    """App. gains: the diagonals (S, d) of the pullback of the full-order Kd over ~``n_samples`` evenly spaced
    training states, and each latent axis's spread (95th / 5th percentile) (d,)."""
    q = np.asarray(q_train).reshape(-1, np.asarray(q_train).shape[-1])
    sample = q[:: max(1, q.shape[0] // n_samples)]
    diag = np.diagonal(pullback_gains(model, sample, np.diag(kd_full)), axis1=1, axis2=2)
    return diag, np.percentile(diag, 95, axis=0) / np.percentile(diag, 5, axis=0)


def holding_force(model: ROLNN, system: AugmentedPendulum, references: list[TabulatedReference]) -> tuple[dict, str]:
    """Chapter 03's diagnosis: the relative error of the lifted holding force d rho^T g at each set point, for the
    learned model, for the true system pulled back through the learned embedding (nominal) and the floor of any
    lift d rho^T tau, and that floor for the ideal chart (the pendulum angles of h^-1: d rho = (dh^-1)[:3]).
    Returns the summary (medians and the learned model's range) and a Markdown table for the chapter."""
    hold = [feedforward_error(model, system, ref, np.array([0.0])) for ref in references]
    rel, rel_nom, rel_floor = (np.array([h[k] for h in hold]) for k in
                               ("median_relative", "nominal_median_relative", "floor_median_relative"))
    ideal = []
    for ref in references:
        q_d = ref(0.0)[0]
        ideal.append(lift_floor(np.linalg.inv(system.dh(system.h_inv(q_d)))[:3],
                                system.dynamics_terms(q_d, np.zeros(system.n))[2]))
    ideal = np.array(ideal)
    summary = {"median": float(np.median(rel)), "min": float(rel.min()), "max": float(rel.max()),
               "nominal_median": float(np.median(rel_nom)), "floor_median": float(np.median(rel_floor)),
               "ideal_chart_floor_median": float(np.median(ideal))}

    def row(label: str, x: np.ndarray) -> str:
        return f"| {label} | {100 * np.median(x):.0f} % | {100 * x.min():.0f}-{100 * x.max():.0f} % |\n"

    text = (f"Relative error of the lifted holding force at the {len(hold)} set points (median $\\lVert g \\rVert$ "
            f"{np.median([h['median_exact_norm'] for h in hold]):.1f}):\n\n"
            "| lift | median | range |\n|---|---|---|\n"
            + row("learned latent model", rel)
            + row("true system pulled back through the learned embedding (a perfect latent model)", rel_nom)
            + row("best possible lift $d\\rho^\\intercal\\tau$ (the part of $g$ outside its range)", rel_floor)
            + row("best lift of the ideal chart (the mesh forces any 3-D chart drops)", ideal)
            + "\nThe best possible lift is $\\min_\\tau \\lVert d\\rho^\\intercal\\tau - g\\rVert / \\lVert g\\rVert$: "
            "no latent model can lift the rest.")
    return summary, text


