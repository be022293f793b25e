"""What every controller shares: the call signature, the checks of gains, references and states, and the
outcome "diverged".

A controller is a callable ``controller(t, q, qd) -> tau``: a generalized force (n,) in observed q-coordinates, or,
for an underactuated system, its m inputs. :class:`LatentModel` is what a latent controller needs of a learned
model (:class:`rolnn.core.model.ROLNN` is one).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import torch

if TYPE_CHECKING:
    from rolnn.systems.base import System


class Diverged(FloatingPointError):
    """A closed loop or simulation diverged (a NaN/Inf or runaway state or force): an outcome of the experiment
    that a study records ("diverged, k of n"), unlike a malformed controller or reference, which raises
    ValueError and stops the run."""


@runtime_checkable
class Controller(Protocol):
    """``controller(t, q, qd) -> tau``: q, qd (n,) float64, tau (n,) (or the m inputs of an underactuated lift)."""

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class LatentModel(Protocol):
    """A learned reduced model as the latent controllers use it: dimensions ``n`` (observed) and ``d`` (latent),
    the encoder ``encode`` (..., n) -> (..., d), the autoencoder ``ae`` (its jets give d rho, Eq.
    torque_reconstruction), the latent Lagrangian network ``lnn`` (M, C, D, g), and the learned actuation
    ``actuation`` (None without one). :class:`rolnn.core.model.ROLNN` is one."""

    n: int
    d: int
    ae: torch.nn.Module
    lnn: torch.nn.Module
    actuation: torch.nn.Module | None

    def encode(self, q: torch.Tensor) -> torch.Tensor: ...

    def decode(self, z: torch.Tensor) -> torch.Tensor: ...


class BatchLaw(Protocol):
    """K controllers of one kind stepped together (the batched closed loop of several trials of an experiment):
    ``law(t, q, qd, rows) -> tau``, q, qd (R, n) the states of the trials ``rows`` (indices into the stacked
    controllers), tau (R, n) (or (R, m)); a NaN row marks a trial whose loop diverged (what the controller alone
    raises :class:`Diverged` for). Built by a controller class's ``stack(controllers)``."""

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray, rows: np.ndarray) -> np.ndarray: ...


def stack_controllers(controllers: list) -> BatchLaw | None:
    """The batched law of ``controllers`` where all are of one class with a ``stack`` classmethod and it accepts
    them (same model, same kind of reference); None otherwise (the caller then calls each alone)."""
    kinds = {type(c) for c in controllers}
    if len(kinds) != 1:
        return None
    stack = getattr(next(iter(kinds)), "stack", None)
    return stack(controllers) if callable(stack) else None


def stacked_gains(controllers: list, name: str) -> np.ndarray:
    """The gain ``name`` (``"Kp"``/``"Kd"``) of each controller, (K, a, a)."""
    return np.stack([getattr(c, name) for c in controllers])


class StackedReference:
    """K references read together: ``ref(t, rows) -> (q_d, qd_d, qdd_d)``, each (R, n). Tables of one grid and
    length (:class:`rolnn.control.references.TabulatedReference`, the experiments' references) are stacked once
    and indexed; any other references are read one by one and checked as :func:`reference_at` checks one."""

    def __init__(self, references: list, n: int) -> None:
        from rolnn.control.references import TabulatedReference

        self.references, self.n = references, n
        self.table = None
        first = references[0]
        if all(isinstance(r, TabulatedReference) and r.dt == first.dt and r.q.shape == first.q.shape
               and r.n == n for r in references):
            self.table = first
            self.q = np.stack([r.q for r in references])
            self.qd = np.stack([r.qd for r in references])
            self.qdd = np.stack([r.qdd for r in references])

    def __call__(self, t: float, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.table is not None:
            k = self.table.index(t)
            if k == self.q.shape[1] - 1 and t > self.table.t[-1] + 0.5 * self.table.dt:  # past the end: at rest
                zero = np.zeros((len(rows), self.n))
                return self.q[rows, k], zero, zero
            return self.q[rows, k], self.qd[rows, k], self.qdd[rows, k]
        samples = [reference_at(self.references[i], t, self.n) for i in rows]
        return tuple(np.stack([s[j] for s in samples]) for j in range(3))


def batch_mv(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Row-wise matrix-vector products: a (R, p, q), x (R, q) -> (R, p)."""
    return (a @ x[:, :, None])[:, :, 0]


class SystemController:
    """A controller built from a system's exact model: ``cls(system, Kp, Kd, reference)``. One registry
    constructor for all of them, which says what is missing (``needs``) when no system is given."""

    needs = "the system (its exact model)"

    @classmethod
    def build(cls, reference: object, kp: object, kd: object, *, system: System | None = None,
              **_: object) -> Controller:
        """The registry's constructor (:func:`rolnn.control.make_controller`)."""
        if system is None:
            raise ValueError(f"{cls.__name__} needs {cls.needs}: make_controller(..., system=...)")
        return cls(system, kp, kd, reference)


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


def validate_gain(gain: object, n: int, name: str) -> np.ndarray:
    """Return ``gain`` as an (n, n) symmetric positive definite float64 matrix.

    A 1-D array of length n is read as a diagonal. Raises ``ValueError`` naming ``name`` for a wrong
    shape, NaN/Inf entries, asymmetry or a non-positive eigenvalue.
    """
    raw = np.asarray(gain)
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"gain {name} must be real, got dtype {raw.dtype}")
    k = raw.astype(np.float64)
    if k.ndim == 1:
        k = np.diag(k)
    if k.shape != (n, n):
        raise ValueError(f"gain {name} must have shape ({n},) or ({n}, {n}), got {np.asarray(gain).shape}")
    if not np.all(np.isfinite(k)):
        raise ValueError(f"gain {name} contains NaN or Inf")
    if not np.allclose(k, k.T, rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(k).max()))):
        raise ValueError(f"gain {name} must be symmetric")
    lam_min = float(np.linalg.eigvalsh(k).min())
    if lam_min <= 0:
        raise ValueError(f"gain {name} must be positive definite; smallest eigenvalue is {lam_min:.3g}")
    return k


def reference_at(reference: object, t: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``reference(t)`` checked: three real, finite arrays of shape (n,) (q_d, qd_d, qdd_d); ValueError naming the
    problem otherwise (a scalar, a (1,) or an (n + 1,) array would broadcast or be cut silently)."""
    out = reference(t)
    if not isinstance(out, tuple | list) or len(out) != 3:
        raise ValueError(f"reference({t:.4f}) must return (q_d, qd_d, qdd_d), got {type(out).__name__}")
    arrays = []
    for label, x in zip(("q_d", "qd_d", "qdd_d"), out, strict=True):
        a = np.asarray(x)
        if a.dtype.kind not in "biuf" or a.shape != (n,):
            raise ValueError(f"reference({t:.4f}) returned {label} of shape {a.shape} and dtype {a.dtype}; each of "
                             f"q_d, qd_d, qdd_d must be a real array of shape ({n},)")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"reference({t:.4f}) returned a non-finite {label}: {a}")
        arrays.append(a)
    return arrays[0], arrays[1], arrays[2]


def check_state(q: object, qd: object, n: int, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The state as float64 (n,) arrays (lists and tuples accepted); ValueError for a wrong shape or a non-real
    value, :class:`Diverged` for NaN/Inf (a closed loop that blew up)."""
    qa, qda = np.asarray(q), np.asarray(qd)
    if qa.shape != (n,) or qda.shape != (n,) or qa.dtype.kind not in "biuf" or qda.dtype.kind not in "biuf":
        raise ValueError(f"controller expects real q, qd of shape ({n},), got {qa.shape} {qa.dtype} and "
                         f"{qda.shape} {qda.dtype}")
    qa, qda = qa.astype(np.float64), qda.astype(np.float64)
    if not math.isfinite(qa.sum() + qda.sum()):
        raise Diverged(f"controller got a NaN/Inf state at t = {t:.4f} s: q = {qa}, qd = {qda}")
    return qa, qda
