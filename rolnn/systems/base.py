"""Shared types of the systems: trajectories, input checks."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


class Diverged(FloatingPointError):
    """A closed loop or simulation diverged (a NaN/Inf or runaway state or force): an outcome of the experiment
    that a study records ("diverged, k of n"), unlike a malformed controller or reference, which raises
    ValueError and stops the run."""


Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]
"""``controller(t, q, qd) -> tau``: a generalized force in observed q-coordinates."""


@dataclass
class Trajectory:
    """A simulated run, sampled at ``t`` (T,): observed ``q, qd, qdd, tau`` (T, n).

    ``tau`` is the generalized force in q-coordinates applied (zero-order hold) on
    ``[t_k, t_k + dt)``; ``qdd`` is the acceleration at ``t_k`` under that force. ``q_aug`` etc. are
    the same run in the simulator's own (augmented) coordinates, where those exist.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    q_aug: np.ndarray | None = None
    qd_aug: np.ndarray | None = None
    qdd_aug: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self) > 1 else float("nan")


def as_state(x: object, n: int, name: str, *, batch: bool = True) -> np.ndarray:
    """Return ``x`` as a float64 array of shape (..., n) (or (n,) if not ``batch``), finite.

    Raises ``ValueError`` naming ``name`` on a wrong shape or a NaN/Inf entry.
    """
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != n or (not batch and arr.ndim != 1):
        want = f"({n},)" if not batch else f"(..., {n})"
        raise ValueError(f"{name} must have shape {want}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or Inf: {arr}")
    return arr


def controller_output(tau: object, n: int, t: float) -> np.ndarray:
    """A controller's force as a float64 (n,) array: ValueError for a wrong shape or a complex/non-numeric value
    (a defect of the controller), :class:`Diverged` for NaN/Inf (the loop blew up)."""
    arr = np.asarray(tau)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"controller returned a {arr.dtype} value at t = {t:.4f} s; it must return a real array of "
                         f"shape ({n},)")
    arr = arr.astype(np.float64)
    if arr.shape != (n,):
        raise ValueError(f"controller returned tau of shape {arr.shape} at t = {t:.4f} s; it must return a real "
                         f"array of shape ({n},)")
    if not np.all(np.isfinite(arr)):
        raise Diverged(f"controller returned a non-finite force at t = {t:.4f} s (the closed loop diverged): {arr}")
    return arr
