"""The pendulum's own controllers, which need its exact model and h^-1: the data-generating PD+ law in augmented
coordinates and the paper's linear-intrusive baseline. Both register themselves in rolnn.control.CONTROLLERS.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rolnn.control import (
    Reference,
    SystemController,
    TabulatedReference,
    check_state,
    reference_at,
    register,
    validate_gain,
)
from rolnn.control.base import StackedReference, batch_mv, stacked_gains
from rolnn.plotting import register_style

if TYPE_CHECKING:
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum


def augmented_state(system: AugmentedPendulum, q: np.ndarray, qd: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The augmented state of observed states q, qd (R, n): a = h^-1(q), the Jacobian j = dh(a) (R, n, n) and
    ad = j^-1 qd, what the pendulum's own controllers act in."""
    a = system.h_inv(q)
    j = system.dh(a)
    return a, j, np.linalg.solve(j, qd[..., None])[..., 0]


class AugmentedPDPlus(SystemController):
    """PD+ (eq. pd_ff_controllaw) written in the simulator's augmented coordinates, returned as a
    q-coordinate force tau = dh^-T tau_aug. Needs the full model and h: the data-generating oracle.

    The diagonal gains act on the physical DoFs (pendulum angles, mesh displacements), so a fast
    pendulum transient does not drag the light mesh along, as a PD+ with diagonal gains in the mixed
    observed coordinates does. ``aug_reference(t)`` gives (a_d, ad_d, add_d) in augmented coordinates.
    """

    gain_space = "augmented"  # ``reference`` in augmented coordinates, gains (15,) on the physical DoFs
    needs = "the pendulum"

    def __init__(self, system: AugmentedPendulum, Kp: object, Kd: object, aug_reference: Reference) -> None:
        self.n = aug_reference.n
        if getattr(system, "n", None) != self.n:
            raise ValueError(f"system has n = {getattr(system, 'n', None)}, the reference n = {self.n}")
        self.Kp = validate_gain(Kp, self.n, "Kp")
        self.Kd = validate_gain(Kd, self.n, "Kd")
        self.system = system
        self.reference = aug_reference

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        q, qd = check_state(q, qd, self.n, t)
        s = self.system
        a = s.h_inv(q)
        j = s.dh(a)
        ad = np.linalg.solve(j, qd)
        a_d, ad_d, add_d = self.reference(t)
        tau_aug = (s.mass_matrix_aug(a) @ add_d + (s.coriolis_aug(a, ad) + s.damping_aug(a)) @ ad_d
                   + s.gravity_aug(a) - self.Kp @ (a - a_d) - self.Kd @ (ad - ad_d))
        return np.linalg.solve(j.T, tau_aug)

    @classmethod
    def stack(cls, controllers: list[AugmentedPDPlus]) -> object:
        """The batched law of K of these controllers (:class:`rolnn.control.base.BatchLaw`), of one system."""
        s = controllers[0].system
        if not all(type(c) is cls and c.system is s for c in controllers):
            return None
        ref = StackedReference([c.reference for c in controllers], s.n)
        kp, kd = stacked_gains(controllers, "Kp"), stacked_gains(controllers, "Kd")

        def law(t: float, q: np.ndarray, qd: np.ndarray, rows: np.ndarray) -> np.ndarray:
            a_d, ad_d, add_d = ref(t, rows)
            a, j, ad = augmented_state(s, q, qd)
            tau_aug = (batch_mv(s.mass_matrix_aug(a), add_d) + batch_mv(s.coriolis_aug(a, ad) + s.damping_aug(a), ad_d)
                       + s.gravity_aug(a) - batch_mv(kp[rows], a - a_d) - batch_mv(kd[rows], ad - ad_d))
            return np.linalg.solve(np.swapaxes(j, -1, -2), tau_aug[:, :, None])[:, :, 0]

        return law


class LinearIntrusive(SystemController):
    """The paper's linear-intrusive baseline: latent coordinates are the 3 pendulum DoFs of q_aug, i.e. the
    linear embedding phi(z) = (I_3 0)^T z in augmented coordinates, with the analytic 3-link model:

        tau_p = M_p zdd_d + (C_p + D_p) zd_d + g_p - Kp (z - z_d) - Kd (zd - zd_d),   tau = dh^-T (tau_p, 0).

    It needs h^-1 and the pendulum's exact model, i.e. full knowledge of the system: it is not deployable."""

    gain_space = "pendulum"  # gains (3,) on its angles
    needs = "the pendulum (h^-1 and its exact model)"

    def __init__(self, system: AugmentedPendulum, Kp: object, Kd: object, reference: Reference) -> None:
        self.n, self.system = system.n, system
        if reference.n != self.n:
            raise ValueError(f"reference has n = {reference.n}, the system n = {self.n}")
        self.Kp = validate_gain(Kp, 3, "Kp")
        self.Kd = validate_gain(Kd, 3, "Kd")
        self.reference = reference
        self.table = None
        if isinstance(reference, TabulatedReference):
            self.table = TabulatedReference(reference.dt, *self._aug_reference(reference.q, reference.qd,
                                                                                reference.qdd))

    def _aug_reference(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
        s = self.system
        a = s.h_inv(q)
        j = s.dh(a)
        ad = np.linalg.solve(j, qd[..., None])[..., 0]
        add = np.linalg.solve(j, (qdd - s.d2h(a, ad))[..., None])[..., 0]
        return a[..., :3], ad[..., :3], add[..., :3]

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        q, qd = check_state(q, qd, self.n, t)
        s = self.system
        if self.table is not None:
            z_d, zd_d, zdd_d = self.table(t)
        else:
            z_d, zd_d, zdd_d = self._aug_reference(*reference_at(self.reference, t, self.n))
        a = s.h_inv(q)
        j = s.dh(a)
        ad = np.linalg.solve(j, qd)
        z, zd = a[:3], ad[:3]
        m = s.mass_matrix_aug(a)[:3, :3]
        c = s.coriolis_aug(a, ad)[:3, :3]
        d = s.damping_aug(a)[:3, :3]
        tau_p = m @ zdd_d + (c + d) @ zd_d + s.gravity_aug(a)[:3] - self.Kp @ (z - z_d) - self.Kd @ (zd - zd_d)
        tau_aug = np.zeros(self.n)
        tau_aug[:3] = tau_p
        return np.linalg.solve(j.T, tau_aug)

    @classmethod
    def stack(cls, controllers: list[LinearIntrusive]) -> object:
        """The batched law of K of these controllers (:class:`rolnn.control.base.BatchLaw`), for tabulated
        references of one system."""
        first = controllers[0]
        s = first.system
        if not all(type(c) is cls and c.system is s and c.table is not None for c in controllers):
            return None
        ref = StackedReference([c.table for c in controllers], 3)
        kp, kd = stacked_gains(controllers, "Kp"), stacked_gains(controllers, "Kd")

        def law(t: float, q: np.ndarray, qd: np.ndarray, rows: np.ndarray) -> np.ndarray:
            z_d, zd_d, zdd_d = ref(t, rows)
            a, j, ad = augmented_state(s, q, qd)
            m = s.mass_matrix_aug(a)[:, :3, :3]
            c = s.coriolis_aug(a, ad)[:, :3, :3]
            d = s.damping_aug(a)[:, :3, :3]
            tau_p = (batch_mv(m, zdd_d) + batch_mv(c + d, zd_d) + s.gravity_aug(a)[:, :3]
                     - batch_mv(kp[rows], a[:, :3] - z_d) - batch_mv(kd[rows], ad[:, :3] - zd_d))
            tau_aug = np.zeros((len(rows), s.n))
            tau_aug[:, :3] = tau_p
            return np.linalg.solve(np.swapaxes(j, -1, -2), tau_aug[:, :, None])[:, :, 0]

        return law


register("linear_intrusive", LinearIntrusive)
register_style("linear_intrusive", "linear-intrusive", "#ff7f0e")
register("augmented_pd_plus", AugmentedPDPlus)
