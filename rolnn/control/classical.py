"""The classical laws, no learned model: the model-free PD and the full-order PD+ law (eq. pd_ff_controllaw) with
a system's exact model. Both are ``controller(t, q, qd) -> tau`` (a generalized force in q-coordinates).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rolnn.control.base import (
    StackedReference,
    SystemController,
    batch_mv,
    check_state,
    reference_at,
    stacked_gains,
    validate_gain,
)
from rolnn.control.references import Reference

if TYPE_CHECKING:
    from rolnn.systems.base import ExactModel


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

    @classmethod
    def stack(cls, controllers: list[PD]) -> object:
        """The batched law of K of these controllers (:class:`rolnn.control.base.BatchLaw`)."""
        n = controllers[0].n
        kp, kd = stacked_gains(controllers, "Kp"), stacked_gains(controllers, "Kd")
        ref = StackedReference([c.reference for c in controllers], n)
        system = getattr(controllers[0], "system", None)
        if system is not None and any(c.system is not system for c in controllers):
            return None

        def law(t: float, q: np.ndarray, qd: np.ndarray, rows: np.ndarray) -> np.ndarray:
            q_d, qd_d, qdd_d = ref(t, rows)
            tau = -batch_mv(kp[rows], q - q_d) - batch_mv(kd[rows], qd - qd_d)
            return tau if system is None else tau + system.feedforward(q, qd, qd_d, qdd_d)

        return law


class PDPlus(SystemController, PD):
    """PD+ with a model (eq. pd_ff_controllaw): tau = M qdd_d + (C + D) qd_d + g - Kp e - Kd e_dot.

    ``system`` must provide ``feedforward(q, qd, qd_d, qdd_d)``, e.g. the exact
    :class:`rolnn.systems.pendulum.AugmentedPendulum`.
    """

    def __init__(self, system: ExactModel, Kp: object, Kd: object, reference: Reference) -> None:
        super().__init__(Kp, Kd, reference)
        if getattr(system, "n", None) != self.n:
            raise ValueError(f"system has n = {getattr(system, 'n', None)}, the reference n = {self.n}")
        self.system = system

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        q, qd = check_state(q, qd, self.n, t)
        q_d, qd_d, qdd_d = reference_at(self.reference, t, self.n)
        ff = self.system.feedforward(q, qd, qd_d, qdd_d)
        return ff - self.Kp @ (q - q_d) - self.Kd @ (qd - qd_d)
