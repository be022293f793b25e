"""Controllers. All share ``controller(t, q, qd) -> tau`` (a generalized force in q-coordinates).

This module holds the model-free PD and the full-order PD+ law (eq. pd_ff_controllaw); the latent
controllers of paper Sec. method_part1 come with the control issue.
"""

from __future__ import annotations

import math

import numpy as np

from rolnn.references import Reference


def validate_gain(gain: object, n: int, name: str) -> np.ndarray:
    """Return ``gain`` as an (n, n) symmetric positive definite float64 matrix.

    A 1-D array of length n is read as a diagonal. Raises ``ValueError`` naming ``name`` for a wrong
    shape, NaN/Inf entries, asymmetry or a non-positive eigenvalue.
    """
    k = np.asarray(gain, dtype=np.float64)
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


def _check_state(q: np.ndarray, qd: np.ndarray, n: int, t: float) -> None:
    if q.shape != (n,) or qd.shape != (n,):
        raise ValueError(f"controller expects q, qd of shape ({n},), got {q.shape} and {qd.shape}")
    if not (math.isfinite(q.sum()) and math.isfinite(qd.sum())):
        raise ValueError(f"controller got a NaN/Inf state at t = {t:.4f} s: q = {q}, qd = {qd}")


class PD:
    """Model-free PD: tau = -Kp (q - q_d) - Kd (qd - qd_d) (eq. pd_ff_controllaw without tau_FF)."""

    def __init__(self, Kp: object, Kd: object, reference: Reference) -> None:
        self.n = reference.n
        self.Kp = validate_gain(Kp, self.n, "Kp")
        self.Kd = validate_gain(Kd, self.n, "Kd")
        self.reference = reference

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        _check_state(q, qd, self.n, t)
        q_d, qd_d, _ = self.reference(t)
        return -self.Kp @ (q - q_d) - self.Kd @ (qd - qd_d)


class PDPlus(PD):
    """PD+ with a model (eq. pd_ff_controllaw): tau = M qdd_d + (C + D) qd_d + g - Kp e - Kd e_dot.

    ``system`` must provide ``feedforward(q, qd, qd_d, qdd_d)``, e.g. the exact
    :class:`rolnn.systems.AugmentedPendulum`.
    """

    def __init__(self, system: object, Kp: object, Kd: object, reference: Reference) -> None:
        super().__init__(Kp, Kd, reference)
        if getattr(system, "n", None) != self.n:
            raise ValueError(f"system has n = {getattr(system, 'n', None)}, the reference n = {self.n}")
        self.system = system

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        _check_state(q, qd, self.n, t)
        q_d, qd_d, qdd_d = self.reference(t)
        ff = self.system.feedforward(q, qd, qd_d, qdd_d)
        return ff - self.Kp @ (q - q_d) - self.Kd @ (qd - qd_d)



class AugmentedPDPlus:
    """PD+ (eq. pd_ff_controllaw) written in the simulator's augmented coordinates, returned as a
    q-coordinate force tau = dh^-T tau_aug. Needs the full model and h: the data-generating oracle.

    The diagonal gains act on the physical DoFs (pendulum angles, mesh displacements), so a fast
    pendulum transient does not drag the light mesh along, as a PD+ with diagonal gains in the mixed
    observed coordinates does. ``aug_reference(t)`` gives (a_d, ad_d, add_d) in augmented coordinates.
    """

    def __init__(self, system: object, Kp: object, Kd: object, aug_reference: Reference) -> None:
        self.n = aug_reference.n
        if getattr(system, "n", None) != self.n:
            raise ValueError(f"system has n = {getattr(system, 'n', None)}, the reference n = {self.n}")
        self.Kp = validate_gain(Kp, self.n, "Kp")
        self.Kd = validate_gain(Kd, self.n, "Kd")
        self.system = system
        self.reference = aug_reference

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        _check_state(q, qd, self.n, t)
        s = self.system
        a = s.h_inv(q)
        j = s.dh(a)
        ad = np.linalg.solve(j, qd)
        a_d, ad_d, add_d = self.reference(t)
        tau_aug = (s.mass_matrix_aug(a) @ add_d + (s.coriolis_aug(a, ad) + s.damping_aug(a)) @ ad_d
                   + s.gravity_aug(a) - self.Kp @ (a - a_d) - self.Kd @ (ad - ad_d))
        return np.linalg.solve(j.T, tau_aug)
