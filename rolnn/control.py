"""Controllers. All share ``controller(t, q, qd) -> tau`` (a generalized force in q-coordinates).

The model-free PD and the full-order PD+ law (eq. pd_ff_controllaw), the RO-LNN latent PD+ law and its
hybrid (Sec. method_part1), the linear-intrusive baseline, and the underactuated lift with a learned actuation
(Sec. method_part2; it returns the m inputs instead of a generalized force).
"""

from __future__ import annotations

import math

import numpy as np

from rolnn.references import Reference
from rolnn.systems.base import Diverged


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


def _check_state(q: object, qd: object, n: int, t: float) -> tuple[np.ndarray, np.ndarray]:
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


class PD:
    """Model-free PD: tau = -Kp (q - q_d) - Kd (qd - qd_d) (eq. pd_ff_controllaw without tau_FF)."""

    def __init__(self, Kp: object, Kd: object, reference: Reference) -> None:
        self.n = reference.n
        self.Kp = validate_gain(Kp, self.n, "Kp")
        self.Kd = validate_gain(Kd, self.n, "Kd")
        self.reference = reference

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        q, qd = _check_state(q, qd, self.n, t)
        q_d, qd_d, _ = reference_at(self.reference, t, self.n)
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
        q, qd = _check_state(q, qd, self.n, t)
        q_d, qd_d, qdd_d = reference_at(self.reference, t, self.n)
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
        q, qd = _check_state(q, qd, self.n, t)
        s = self.system
        a = s.h_inv(q)
        j = s.dh(a)
        ad = np.linalg.solve(j, qd)
        a_d, ad_d, add_d = self.reference(t)
        tau_aug = (s.mass_matrix_aug(a) @ add_d + (s.coriolis_aug(a, ad) + s.damping_aug(a)) @ ad_d
                   + s.gravity_aug(a) - self.Kp @ (a - a_d) - self.Kd @ (ad - ad_d))
        return np.linalg.solve(j.T, tau_aug)


# ----------------------------------------------------------------------------- latent controllers
class _LatentReference:
    """The latent reference of an observed one: z_d = rho(q_d), zd_d = d rho qd_d,
    zdd_d = d rho qdd_d + d2rho[qd_d, qd_d]; tabulated references are encoded once, in batch."""

    def __init__(self, model: object, reference: Reference) -> None:
        from rolnn.latent import encode_reference
        from rolnn.references import ConstantReference, TabulatedReference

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


def _latent_backend(model: object, backend: str):
    from rolnn.latent import FastLatent, TorchLatent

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

    def __init__(self, model: object, Kp: object, Kd: object, reference: Reference, backend: str = "fast",
                 latent: object | None = None, latent_reference: object | None = None) -> None:
        self.n, self.d = model.n, model.d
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
        q, qd = _check_state(q, qd, self.n, t)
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


class HybridLatentPD(LatentPDPlus):
    """Eq. fom_pd_lat_ff_controllaw: the RO-LNN feedforward lifted by d rho^T plus a full-order PD,
    tau = d rho(q)^T tau_FF - Kp (q - q_d) - Kd (qd - qd_d). Gains are full-order (n, n)."""

    def __init__(self, model: object, Kp: object, Kd: object, reference: Reference, backend: str = "fast") -> None:
        n, d = model.n, model.d
        super().__init__(model, np.eye(d), np.eye(d), reference, backend)
        self.Kp = validate_gain(Kp, n, "Kp")
        self.Kd = validate_gain(Kd, n, "Kd")

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        tau_ff, lt = self.latent_torque(t, q, qd, feedback=False)
        q_d, qd_d, _ = reference_at(self.reference, t, self.n)
        return lt.drho.T @ tau_ff - self.Kp @ (q - q_d) - self.Kd @ (qd - qd_d)


class LinearIntrusive:
    """The paper's linear-intrusive baseline: latent coordinates are the 3 pendulum DoFs of q_aug, i.e. the
    linear embedding phi(z) = (I_3 0)^T z in augmented coordinates, with the analytic 3-link model:

        tau_p = M_p zdd_d + (C_p + D_p) zd_d + g_p - Kp (z - z_d) - Kd (zd - zd_d),   tau = dh^-T (tau_p, 0).

    It needs h^-1 and the pendulum's exact model, i.e. full knowledge of the system: it is not deployable."""

    def __init__(self, system: object, Kp: object, Kd: object, reference: Reference) -> None:
        from rolnn.references import TabulatedReference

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
        q, qd = _check_state(q, qd, self.n, t)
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


def numpy_mlp(net: object) -> callable:
    """A float64 numpy copy of a Softplus :class:`rolnn.lagrangian.MLP` for one input vector (the control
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

    def __init__(self, model: object, Kp: object, Kd: object, reference: Reference, backend: str = "fast",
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
