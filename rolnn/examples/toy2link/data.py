"""Tiny data sets of the toy system: unforced runs and regulation runs under an observed-coordinate PD
(:class:`rolnn.control.PD`) towards random set points on the observed manifold, from random initial states.

A :class:`ToyDataset` has the arrays ``q, qd, qdd, tau`` (N, K, 4) that
:func:`rolnn.core.training.make_windows` reads; its size is a :class:`ToyScale`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rolnn.control import PD, ConstantReference
from rolnn.systems.base import RunSet, Scale

from .mechanics import ToyPendulum

DATA_GAINS = (np.full(4, 20.0), np.full(4, 3.0))
"""Kp, Kd (diagonal, y-coordinates) of the regulation runs: a stiff, well-damped PD about the set point."""


@dataclass(frozen=True)
class ToyScale(Scale):
    """The size of a toy experiment: runs of ``duration`` s (``n_unforced`` + ``n_regulation``), ``n_windows``
    training windows, ``epochs`` of training. The defaults are a few-second check, not a study."""

    name: str = "toy"
    n_unforced: int = 2
    n_regulation: int = 4
    duration: float = 0.5
    n_windows: int = 256
    epochs: int = 6


class ToyDataset(RunSet):
    """Runs sampled at ``t`` (K,): observed ``q, qd, qdd, tau`` (N, K, 4), the physical ``q_aug, qd_aug``
    (N, K, 2) and each run's ``kind`` (``"unforced"`` or ``"regulation"``): a :class:`rolnn.systems.base.RunSet`."""


def sample_state(system: ToyPendulum, rng: np.random.Generator, angle: float = 1.0,
                 rate: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An observed state (y, yd) of physical angles uniform in +-``angle`` rad and rates in +-``rate`` rad/s."""
    return system.from_phys(rng.uniform(-angle, angle, 2), rng.uniform(-rate, rate, 2))


def generate_dataset(system: ToyPendulum, scale: ToyScale, seed: int = 0) -> ToyDataset:
    """The runs of ``scale``, deterministic from ``seed`` (one child seed per run)."""
    kinds = ["unforced"] * scale.n_unforced + ["regulation"] * scale.n_regulation
    trajs = []
    for kind, seq in zip(kinds, np.random.SeedSequence(seed).spawn(len(kinds)), strict=True):
        rng = np.random.default_rng(seq)
        initial = sample_state(system, rng)
        ctrl = None
        if kind == "regulation":
            y_d, _ = sample_state(system, rng)
            ctrl = PD(*DATA_GAINS, ConstantReference(y_d))
        trajs.append(system.simulate(ctrl, scale.duration, initial=initial))
    arrays = {k: np.stack([getattr(tr, k) for tr in trajs]) for k in ("q", "qd", "qdd", "tau", "q_aug", "qd_aug")}
    return ToyDataset(t=trajs[0].t, kind=np.array(kinds), **arrays)
