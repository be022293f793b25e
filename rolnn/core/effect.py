"""A loss on the input's effect (ours, not in eq. loss_RO_LNN; issue: the puppet's input map).

Eq. loss_RO_LNN scores windows of H = 10 steps of 1 ms, over which a wrist command moves the puppet by a few
micrometres beside its own motion: the term d phi^T B_theta u of the latent dynamics hardly enters the loss, and
a model may fit the windows with any input map. This term isolates it: from one state (q0, qd0), the latent
rollout under the recorded input u and under u = 0, decoded, is asked to differ as the system's two runs from
that state differ,

    l_eff = mean_{p, j} | (phi(z_u(t_j)) - phi(z_0(t_j))) - (q_u(t_j) - q_0(t_j)) |^2 / mean |q_u - q_0|^2,

normalised by the data's mean squared effect (l_eff = 1 for a model that predicts no effect at all). The drift
that both runs share (e.g. a rest state that is no equilibrium of the model) cancels in each difference, as in
the step-response check (:func:`rolnn.systems.puppet.checks.actuation_agreement`).

The pairs are counterfactual: the same state run twice. A simulation gives them at once
(:func:`rolnn.systems.puppet.effects.effect_pairs`); a real robot approximately, by repeating a command from a
rest state and holding still from it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class EffectPairs:
    """Counterfactual pairs for :func:`input_effect_loss`: start states q0, qd0 (P, n), the input u (P, S, m)
    held over each of S steps of ``dt`` [s], and the true effect dq (P, J, n): q under u minus q under u = 0 at
    the steps ``at`` (J,) (1 <= at <= S). ``scale``: the mean over pairs and steps of |dq|^2 (the normaliser)."""

    q0: torch.Tensor
    qd0: torch.Tensor
    u: torch.Tensor
    dq: torch.Tensor
    at: tuple[int, ...]
    dt: float

    def __post_init__(self) -> None:
        p, n = self.q0.shape if self.q0.ndim == 2 else (None, None)
        if p is None or self.qd0.shape != self.q0.shape:
            raise ValueError(f"q0, qd0 must be (P, n) of one shape, got {tuple(self.q0.shape)}, "
                             f"{tuple(self.qd0.shape)}")
        if self.u.ndim != 3 or self.u.shape[0] != p:
            raise ValueError(f"u must be (P={p}, S, m), got {tuple(self.u.shape)}")
        s = self.u.shape[1]
        if not self.at or any(not (isinstance(j, int) and 1 <= j <= s) for j in self.at) or \
                list(self.at) != sorted(set(self.at)):
            raise ValueError(f"at must be increasing steps in 1..{s}, got {self.at}")
        if tuple(self.dq.shape) != (p, len(self.at), n):
            raise ValueError(f"dq must be (P, J, n) = {(p, len(self.at), n)}, got {tuple(self.dq.shape)}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be > 0 s, got {self.dt}")
        for name in ("q0", "qd0", "u", "dq"):
            if not torch.isfinite(getattr(self, name)).all():
                raise ValueError(f"EffectPairs.{name} holds NaN or Inf")
        self._scale = float((self.dq.double() ** 2).sum(-1).mean())
        if not self._scale > 0:
            raise ValueError("the pairs' inputs have no effect (dq = 0 everywhere): nothing to learn from")

    def __len__(self) -> int:
        return int(self.q0.shape[0])

    @property
    def scale(self) -> float:
        return self._scale

    def sha256(self) -> str:
        """sha256 of the pairs as stored (part of a run's windows record)."""
        h = hashlib.sha256(repr((self.at, self.dt)).encode())
        for x in (self.q0, self.qd0, self.u, self.dq):
            h.update(str(tuple(x.shape)).encode())
            h.update(x.detach().contiguous().numpy().tobytes())
        return h.hexdigest()

    def batch(self, size: int, seed: list[int]) -> torch.Tensor:
        """``size`` pair indices drawn without replacement by ``np.random.default_rng(seed)`` (deterministic in
        the seed: a resumed run draws what the uninterrupted one drew)."""
        rng = np.random.default_rng(seed)
        return torch.as_tensor(rng.choice(len(self), size=min(size, len(self)), replace=False))


def input_effect_loss(model: object, pairs: EffectPairs, idx: torch.Tensor | None = None,
                      hold: str = "latent") -> torch.Tensor:
    """l_eff of the module docstring on the pairs ``idx`` (default all): one latent rollout of the 2P runs (under
    u, then under 0) from rho(q0, qd0), decoded at the steps ``pairs.at``; a scalar (1 for a model without an input
    effect)."""
    idx = torch.arange(len(pairs)) if idx is None else idx
    q0, qd0, u, dq = pairs.q0[idx], pairs.qd0[idx], pairs.u[idx], pairs.dq[idx]
    z0, zd0 = model.ae.reduce_fast(q0, qd0)
    z2, zd2 = torch.cat([z0, z0]), torch.cat([zd0, zd0])
    zp, _ = model.rollout(z2, zd2, torch.cat([u, torch.zeros_like(u)]), pairs.dt, hold=hold, fused=False)
    b, j = q0.shape[0], len(pairs.at)
    q_hat = model.decode(zp[:, list(pairs.at)].reshape(2 * b * j, -1)).reshape(2, b, j, -1)
    return ((q_hat[0] - q_hat[1] - dq) ** 2).sum(-1).mean() / pairs.scale
