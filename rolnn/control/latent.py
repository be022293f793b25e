"""The RO-LNN latent laws (Sec. method_part1, method_part2): the latent PD+ law lifted by the encoder pullback, its
hybrid with a full-order PD, and the underactuated lift with a learned actuation (it returns the m inputs instead
of a generalized force).
"""

from __future__ import annotations

import math

import numpy as np

from rolnn.control.base import (
    Diverged,
    LatentModel,
    StackedReference,
    batch_mv,
    check_state,
    reference_at,
    stacked_gains,
    validate_gain,
)
from rolnn.control.references import ConstantReference, Reference, TabulatedReference
from rolnn.core.latent import FastLatent, TorchLatent, encode_reference


# ----------------------------------------------------------------------------- latent controllers
class _LatentReference:
    """The latent reference of an observed one: z_d = rho(q_d), zd_d = d rho qd_d,
    zdd_d = d rho qdd_d + d2rho[qd_d, qd_d]; tabulated references are encoded once, in batch."""

    def __init__(self, model: LatentModel, reference: Reference) -> None:
        self.model, self.reference = model, reference
        self._encode = encode_reference
        self.table = None
        self.constant = None
        if isinstance(reference, ConstantReference):  # a set point: encode it once
            q_d, qd_d, qdd_d = reference_at(reference, 0.0, model.n)
            z, zd, zdd = encode_reference(model, q_d[None], qd_d[None], qdd_d[None])
            self.constant = (z[0], zd[0], zdd[0])
        elif isinstance(reference, TabulatedReference):
            self.table = TabulatedReference(reference.dt, *encode_reference(model, reference.q, reference.qd,
                                                                              reference.qdd))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.constant is not None:
            return self.constant
        if self.table is not None:
            return self.table(t)
        q, qd, qdd = reference_at(self.reference, t, self.model.n)
        z, zd, zdd = self._encode(self.model, q[None], qd[None], qdd[None])
        return z[0], zd[0], zdd[0]


def _latent_backend(model: LatentModel, backend: str):
    if backend == "fast":
        return FastLatent(model)
    if backend == "torch":
        return TorchLatent(model)
    raise ValueError(f"backend must be 'fast' or 'torch', got {backend!r}")


class LatentPDPlus:
    """RO-LNN PD+ law (eq. reduced_pd_ff_controllaw) lifted by the encoder pullback (eq. torque_reconstruction):

        tau_c = M(z) zdd_d + (C(z, zd) + D(z)) zd_d + g(z) - Kp (z - z_d) - Kd (zd - zd_d),   tau = d rho(q)^T tau_c

    with the learned latent M, C, D, g. ``backend="fast"`` (closed-form numpy, default) or ``"torch"``
    (the reference implementation). Gains are latent (d, d)."""

    gain_space = "latent"

    @classmethod
    def build(cls, reference: Reference, kp: object, kd: object, *, model: LatentModel | None = None,
              **options: object) -> LatentPDPlus:
        """The registry's constructor (:func:`rolnn.control.make_controller`): needs the learned ``model``;
        ``options`` are the class's own keywords (e.g. ``backend``)."""
        if model is None:
            raise ValueError(f"{cls.__name__} needs the learned model: make_controller(..., model=...)")
        options.pop("system", None)
        return cls(model, kp, kd, reference, **options)

    def __init__(self, model: LatentModel, Kp: object, Kd: object, reference: Reference, backend: str = "fast",
                 latent: object | None = None, latent_reference: object | None = None) -> None:
        self.n, self.d = model.n, model.d
        self.model = model
        if reference.n != self.n:
            raise ValueError(f"reference has n = {reference.n}, the model n = {self.n}")
        self.Kp = validate_gain(Kp, self.d, "Kp")
        self.Kd = validate_gain(Kd, self.d, "Kd")
        # ``latent(q, qd) -> LatentTerms`` and ``latent_reference(t) -> (z_d, zd_d, zdd_d)`` may be injected,
        # e.g. an exact reduced model in the tests; by default both come from the learned RO-LNN.
        self.latent = latent if latent is not None else _latent_backend(model, backend)
        self.reference = reference
        self.latent_reference = latent_reference if latent_reference is not None else _LatentReference(model, reference)

    def latent_torque(self, t: float, q: np.ndarray, qd: np.ndarray, feedback: bool = True):
        q, qd = check_state(q, qd, self.n, t)
        try:
            lt = self.latent(q, qd)  # the fast path raises FloatingPointError on non-finite terms
        except FloatingPointError as exc:
            raise Diverged(f"at t = {t:.4f} s: {exc}; the closed loop diverged, lower the gains") from exc
        z_d, zd_d, zdd_d = self.latent_reference(t)
        tau = lt.M @ zdd_d + (lt.C + lt.D) @ zd_d + lt.g
        if feedback:
            tau = tau - self.Kp @ (lt.z - z_d) - self.Kd @ (lt.zd - zd_d)
        return tau, lt

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        tau, lt = self.latent_torque(t, q, qd)
        return lt.drho.T @ tau

    @classmethod
    def _stack_parts(cls, controllers: list[LatentPDPlus]) -> tuple | None:
        """The shared fast latent path and the stacked latent references of K controllers of one model, or None
        (another model, an injected latent path)."""
        first = controllers[0]
        if not all(type(c) is cls and c.model is first.model and isinstance(c.latent, FastLatent)
                   for c in controllers):
            return None
        lat_refs = [getattr(c.latent_reference, "table", None) or c.latent_reference for c in controllers]
        return first.latent, StackedReference(lat_refs, first.d)

    def _batch_torque(self, fast: FastLatent, lat_ref: StackedReference, kp: np.ndarray | None,
                      kd: np.ndarray | None, t: float, q: np.ndarray, qd: np.ndarray, rows: np.ndarray
                      ) -> tuple[np.ndarray, object]:
        lt, _ = fast.batch(q, qd)  # rows outside the data come back NaN: those loops diverged
        z_d, zd_d, zdd_d = lat_ref(t, rows)
        tau = batch_mv(lt.M, zdd_d) + batch_mv(lt.C + lt.D, zd_d) + lt.g
        if kp is not None:
            tau = tau - batch_mv(kp[rows], lt.z - z_d) - batch_mv(kd[rows], lt.zd - zd_d)
        return tau, lt

    @classmethod
    def stack(cls, controllers: list[LatentPDPlus]) -> object:
        """The batched law of K of these controllers (:class:`rolnn.control.base.BatchLaw`): one
        :meth:`rolnn.core.latent.FastLatent.batch` call per step for all trials."""
        parts = cls._stack_parts(controllers)
        if parts is None:
            return None
        fast, lat_ref = parts
        kp, kd = stacked_gains(controllers, "Kp"), stacked_gains(controllers, "Kd")
        first = controllers[0]

        def law(t: float, q: np.ndarray, qd: np.ndarray, rows: np.ndarray) -> np.ndarray:
            tau, lt = first._batch_torque(fast, lat_ref, kp, kd, t, q, qd, rows)
            return batch_mv(np.swapaxes(lt.drho, -1, -2), tau)

        return law


class HybridLatentPD(LatentPDPlus):
    """Eq. fom_pd_lat_ff_controllaw: the RO-LNN feedforward lifted by d rho^T plus a full-order PD,
    tau = d rho(q)^T tau_FF - Kp (q - q_d) - Kd (qd - qd_d). Gains are full-order (n, n)."""

    gain_space = "full"

    def __init__(self, model: LatentModel, Kp: object, Kd: object, reference: Reference, backend: str = "fast") -> None:
        n, d = model.n, model.d
        super().__init__(model, np.eye(d), np.eye(d), reference, backend)
        self.Kp = validate_gain(Kp, n, "Kp")
        self.Kd = validate_gain(Kd, n, "Kd")

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        tau_ff, lt = self.latent_torque(t, q, qd, feedback=False)
        q_d, qd_d, _ = reference_at(self.reference, t, self.n)
        return lt.drho.T @ tau_ff - self.Kp @ (q - q_d) - self.Kd @ (qd - qd_d)

    @classmethod
    def stack(cls, controllers: list[HybridLatentPD]) -> object:
        """The batched law of K of these controllers (:class:`rolnn.control.base.BatchLaw`)."""
        parts = cls._stack_parts(controllers)
        if parts is None:
            return None
        fast, lat_ref = parts
        kp, kd = stacked_gains(controllers, "Kp"), stacked_gains(controllers, "Kd")
        ref = StackedReference([c.reference for c in controllers], controllers[0].n)
        first = controllers[0]

        def law(t: float, q: np.ndarray, qd: np.ndarray, rows: np.ndarray) -> np.ndarray:
            tau_ff, lt = first._batch_torque(fast, lat_ref, None, None, t, q, qd, rows)
            q_d, qd_d, _ = ref(t, rows)
            return (batch_mv(np.swapaxes(lt.drho, -1, -2), tau_ff) - batch_mv(kp[rows], q - q_d)
                    - batch_mv(kd[rows], qd - qd_d))

        return law


def numpy_mlp(net: object) -> callable:
    """A float64 numpy copy of a Softplus :class:`rolnn.core.lagrangian.MLP` for one input vector (the control
    hot path; equal to the torch network to round-off)."""
    layers = [(lin.weight.detach().double().numpy().copy(), lin.bias.detach().double().numpy().copy())
              for lin in net.layers]

    def f(x: np.ndarray) -> np.ndarray:
        for w, b in layers[:-1]:
            x = np.logaddexp(0.0, w @ x + b)
        w, b = layers[-1]
        return w @ x + b

    return f


class UnderactuatedLatentPDPlus(LatentPDPlus):
    """Eq. underactuated_torque_reconstruction: u = B_theta(q)^+ d rho(q)^T tau_c with the latent PD+ torque
    tau_c of eq. reduced_pd_ff_controllaw and B^+ the identity-weighted (Moore-Penrose) pseudo-inverse of the
    learned actuation B_theta(q) (n x m). Returns the m inputs (for the puppet: the bar's angular velocity).

    ``u_max`` (optional) scales u down to that Euclidean norm, as a robot's velocity limit would; the
    number of saturated steps is counted in ``self.saturated``."""

    stack = None  # not batched: its loops (the puppet's) run one at a time

    def __init__(self, model: LatentModel, Kp: object, Kd: object, reference: Reference, backend: str = "fast",
                 actuation: object | None = None, u_max: float | None = None) -> None:
        super().__init__(model, Kp, Kd, reference, backend)
        if actuation is None:
            if getattr(model, "actuation", None) is None:
                raise ValueError("the model has no learned actuation B_theta; pass actuation=callable(q) -> (n, m)")
            mlp = numpy_mlp(model.actuation.net)
            n, m = model.actuation.n, model.actuation.m

            def actuation(q: np.ndarray) -> np.ndarray:
                return mlp(np.asarray(q, dtype=float)).reshape(n, m)

        if u_max is not None and not (math.isfinite(u_max) and u_max > 0):
            raise ValueError(f"u_max must be a positive number or None, got {u_max}")
        self.actuation = actuation
        self.u_max = u_max
        self.saturated = 0

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        tau, lt = self.latent_torque(t, q, qd)
        b = np.asarray(self.actuation(q), dtype=float)
        if b.ndim != 2 or b.shape[0] != self.n:
            raise ValueError(f"actuation B(q) must have shape ({self.n}, m), got {b.shape}")
        u = np.linalg.pinv(b) @ (lt.drho.T @ tau)
        if self.u_max is not None:
            norm = float(np.linalg.norm(u))
            if norm > self.u_max:
                u = u * (self.u_max / norm)
                self.saturated += 1
        return u
