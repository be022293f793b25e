"""References: ``reference(t) -> (q_d, qd_d, qdd_d)``, each of shape (n,).

Sine references per joint (App. datasets-models-pendulum) are defined in augmented coordinates and
mapped to observed coordinates by :class:`ObservedReference` with h, dh and d2h.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from rolnn.control.base import as_state

RefSample = tuple[np.ndarray, np.ndarray, np.ndarray]


class Reference(Protocol):
    n: int

    def __call__(self, t: float) -> RefSample: ...


class ConstantReference:
    """A set point: q_d constant, qd_d = qdd_d = 0 (regulation)."""

    def __init__(self, q_d: np.ndarray) -> None:
        self.q_d = as_state(q_d, np.asarray(q_d).shape[-1], "q_d", batch=False)
        self.n = self.q_d.shape[0]
        self._zero = np.zeros(self.n)

    def __call__(self, t: float) -> RefSample:
        return self.q_d, self._zero, self._zero


class SineReference:
    """q_ref,i = offset_i + A_i sin(2 pi f_i t + phi_i) with analytic derivatives, all (n,)."""

    def __init__(self, amplitude: np.ndarray, frequency: np.ndarray, phase: np.ndarray,
                 offset: np.ndarray | None = None) -> None:
        self.amplitude = as_state(amplitude, np.asarray(amplitude).shape[-1], "amplitude", batch=False)
        self.n = self.amplitude.shape[0]
        self.frequency = as_state(frequency, self.n, "frequency", batch=False)
        self.phase = as_state(phase, self.n, "phase", batch=False)
        self.offset = np.zeros(self.n) if offset is None else as_state(offset, self.n, "offset", batch=False)
        if np.any(self.frequency < 0):
            raise ValueError(f"frequency must be >= 0, got {self.frequency}")
        self._w = 2 * np.pi * self.frequency

    @classmethod
    def through(cls, q0: np.ndarray, amplitude: np.ndarray, frequency: np.ndarray) -> SineReference:
        """The paper's sine: phase phi_i = arcsin(q0_i / A_i) so that it starts at q0 where |q0_i| <= |A_i|
        (the ratio is clipped to [-1, 1] otherwise; App. datasets-models-pendulum)."""
        amplitude = np.asarray(amplitude, dtype=float)
        ratio = np.divide(q0, amplitude, out=np.zeros_like(amplitude), where=amplitude != 0)
        return cls(amplitude, frequency, np.arcsin(np.clip(ratio, -1.0, 1.0)))

    def __call__(self, t: float) -> RefSample:
        arg = self._w * t + self.phase
        s, c = np.sin(arg), np.cos(arg)
        return (self.offset + self.amplitude * s, self.amplitude * self._w * c, -self.amplitude * self._w**2 * s)


class TabulatedReference:
    """A reference given on a time grid t_k = k dt: q, qd, qdd (T, n); t is rounded to the nearest sample
    (controllers run at the same 1 kHz grid). Beyond the end the reference holds its last configuration at rest
    (q of the last sample, qd = qdd = 0), as a set point; before t = 0 it is the first sample."""

    def __init__(self, dt: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        self.q = np.asarray(q, dtype=float)
        self.qd = np.asarray(qd, dtype=float)
        self.qdd = np.asarray(qdd, dtype=float)
        if self.q.ndim != 2 or self.q.shape != self.qd.shape or self.q.shape != self.qdd.shape:
            raise ValueError(f"q, qd, qdd must share a shape (T, n), got {self.q.shape}, {self.qd.shape}, "
                             f"{self.qdd.shape}")
        if not np.all(np.isfinite(self.q)) or not np.all(np.isfinite(self.qd)) or not np.all(np.isfinite(self.qdd)):
            raise ValueError("tabulated reference contains NaN or Inf")
        self.dt = float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite sampling period [s], got {dt!r}")
        self.n = self.q.shape[1]
        self.t = np.arange(self.q.shape[0]) * self.dt

    def index(self, t: float) -> int:
        return min(max(int(round(t / self.dt)), 0), self.q.shape[0] - 1)

    def __call__(self, t: float) -> RefSample:
        k = self.index(t)
        if k == self.q.shape[0] - 1 and t > self.t[-1] + 0.5 * self.dt:  # past the end: held at rest
            zero = np.zeros(self.n)
            return self.q[k], zero, zero
        return self.q[k], self.qd[k], self.qdd[k]

    @classmethod
    def sample(cls, ref: Reference, dt: float, n_steps: int) -> TabulatedReference:
        """Tabulate any reference on the grid."""
        vals = [ref(k * dt) for k in range(n_steps)]
        return cls(dt, *(np.stack([v[i] for v in vals]) for i in range(3)))
