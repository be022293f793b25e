"""References: ``reference(t) -> (q_d, qd_d, qdd_d)``, each of shape (n,).

Sine references per joint (App. datasets-models-pendulum) are defined in augmented coordinates and
mapped to observed coordinates by :class:`ObservedReference` with h, dh and d2h.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from rolnn.systems.base import as_state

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


class ObservedReference:
    """Maps a reference in augmented coordinates to observed ones:
    q_d = h(a_d), qd_d = dh ad_d, qdd_d = dh add_d + d2h[ad_d, ad_d]."""

    def __init__(self, system: object, aug_reference: Reference) -> None:
        self.system = system
        self.aug_reference = aug_reference
        self.n = aug_reference.n

    def __call__(self, t: float) -> RefSample:
        a, ad, add = self.aug_reference(t)
        j = self.system.dh(a)
        return self.system.h(a), j @ ad, j @ add + self.system.d2h(a, ad)
