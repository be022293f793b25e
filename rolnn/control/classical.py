"""Controllers. All share ``controller(t, q, qd) -> tau`` (a generalized force in q-coordinates).

The model-free PD and the full-order PD+ law (eq. pd_ff_controllaw), the RO-LNN latent PD+ law and its
hybrid (Sec. method_part1), the linear-intrusive baseline, and the underactuated lift with a learned actuation
(Sec. method_part2; it returns the m inputs instead of a generalized force).
"""

from __future__ import annotations

import numpy as np

from rolnn.control.base import check_state, reference_at, validate_gain
from rolnn.control.references import Reference


class PD:
    """Model-free PD: tau = -Kp (q - q_d) - Kd (qd - qd_d) (eq. pd_ff_controllaw without tau_FF)."""

    gain_space = "full"

    @classmethod
    def build(cls, reference: Reference, kp: object, kd: object, **_: object) -> PD:
        """The registry's constructor (:func:`rolnn.control.make_controller`): needs no model or system."""
        return cls(kp, kd, reference)

    def __init__(self, Kp: object, Kd: object, reference: Reference) -> None:
        self.n = reference.n
        self.Kp = validate_gain(Kp, self.n, "Kp")
        self.Kd = validate_gain(Kd, self.n, "Kd")
        self.reference = reference

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        q, qd = check_state(q, qd, self.n, t)
        q_d, qd_d, _ = reference_at(self.reference, t, self.n)
        return -self.Kp @ (q - q_d) - self.Kd @ (qd - qd_d)


class PDPlus(PD):
    """PD+ with a model (eq. pd_ff_controllaw): tau = M qdd_d + (C + D) qd_d + g - Kp e - Kd e_dot.

    ``system`` must provide ``feedforward(q, qd, qd_d, qdd_d)``, e.g. the exact
    :class:`rolnn.systems.pendulum.AugmentedPendulum`.
    """

    @classmethod
    def build(cls, reference: Reference, kp: object, kd: object, *, system: object | None = None,
              **_: object) -> PDPlus:
        """The registry's constructor: needs the ``system`` (its exact model)."""
        if system is None:
            raise ValueError("PDPlus needs the system (its exact model): make_controller(..., system=...)")
        return cls(system, kp, kd, reference)

    def __init__(self, system: object, Kp: object, Kd: object, reference: Reference) -> None:
        super().__init__(Kp, Kd, reference)
        if getattr(system, "n", None) != self.n:
            raise ValueError(f"system has n = {getattr(system, 'n', None)}, the reference n = {self.n}")
        self.system = system

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        q, qd = check_state(q, qd, self.n, t)
        q_d, qd_d, qdd_d = reference_at(self.reference, t, self.n)
        ff = self.system.feedforward(q, qd, qd_d, qdd_d)
        return ff - self.Kp @ (q - q_d) - self.Kd @ (qd - qd_d)
