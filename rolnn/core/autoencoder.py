"""The biorthogonal autoencoder of the RO-LNN (paper Sec. background_learning_ro_lnn, Otto et al. 2023).

Layer pair l maps R^{n_l} <-> R^{n_{l-1}} with (Phi_l, Psi_l), Psi_l^T Phi_l = I, and one bias b_l:

    encoder  x_{l-1} = s_minus(Psi_l^T (x_l - b_l)),     decoder  x_l = Phi_l s_plus(x_{l-1}) + b_l,

with the smooth invertible leaky activation s_minus(s_plus(x)) = x, so rho(phi(z)) = z by construction
(eq. projectionproperty). Jacobians and second-order terms are propagated layer by layer in closed form
(forward mode), no nested autograd. Inputs are batched: q (B, n), z (B, d).
"""

from __future__ import annotations

import math

import geoopt
import torch
from torch import nn

from rolnn.core.geometry import BiorthogonalManifold, biorthogonal_init


class SmoothLeakyActivation:
    """The activation pair of Otto et al. (2023) with parameter t in (0, pi/4) (authors' code: pi/10).

    s_minus(x) = (c/a) x + sqrt(2)/(a sin t) - (1/a) sqrt((alpha x + beta)^2 + 2a)
    s_plus(x)  = (c/a) x - sqrt(2)/(a sin t) + (1/a) sqrt((alpha x - beta)^2 + 2a)
    with a = csc^2 t - sec^2 t, c = csc^2 t + sec^2 t, alpha = 2/(sin t cos t), beta = sqrt(2)/cos t.
    Asymptotic slopes tan(pi/4 - t) and cot(pi/4 - t); s_minus = s_plus^-1.
    """

    def __init__(self, t: float = math.pi / 10) -> None:
        if not 0 < t < math.pi / 4:
            raise ValueError(f"activation parameter t must lie in (0, pi/4), got {t}")
        s, c = math.sin(t), math.cos(t)
        self.t = t
        self.a = 1 / s**2 - 1 / c**2
        self.c = 1 / s**2 + 1 / c**2
        self.alpha = 2 / (s * c)
        self.beta = math.sqrt(2) / c
        self.shift = math.sqrt(2) / (self.a * s)

    def minus(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """s_minus and its first two derivatives at x."""
        w = self.alpha * x + self.beta
        r = torch.sqrt(w * w + 2 * self.a)
        y = (self.c / self.a) * x + self.shift - r / self.a
        dy = self.c / self.a - self.alpha * w / (self.a * r)
        d2y = -2 * self.alpha**2 / r**3
        return y, dy, d2y

    def plus(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """s_plus and its first two derivatives at x."""
        w = self.alpha * x - self.beta
        r = torch.sqrt(w * w + 2 * self.a)
        y = (self.c / self.a) * x - self.shift + r / self.a
        dy = self.c / self.a + self.alpha * w / (self.a * r)
        d2y = 2 * self.alpha**2 / r**3
        return y, dy, d2y


class _ActivationWithSlope(torch.autograd.Function):
    """(s(x), s'(x)) for s = s_plus (sign +1) or s_minus (sign -1) in one autograd node, backward by s''(x):
    the fast path's first-order jets (the same numbers as :meth:`SmoothLeakyActivation.plus` / ``minus``)."""

    @staticmethod
    def forward(ctx, x, act, sign):  # noqa: ANN001, ANN205
        w = act.alpha * x - sign * act.beta
        r = torch.sqrt(w * w + 2 * act.a)
        y = (act.c / act.a) * x - sign * act.shift + (sign / act.a) * r
        dy = act.c / act.a + (sign * act.alpha / act.a) * (w / r)
        ctx.save_for_backward(dy, (sign * 2 * act.alpha**2) / (r * r * r))
        return y, dy

    @staticmethod
    def backward(ctx, g_y, g_dy):  # noqa: ANN001, ANN205
        dy, d2y = ctx.saved_tensors
        out = g_y * dy if g_y is not None else None
        if g_dy is not None:
            out = g_dy * d2y if out is None else out + g_dy * d2y
        return out, None, None


def reduce_jet(q: torch.Tensor, qd: torch.Tensor, psis: list, biases: list, act: SmoothLeakyActivation
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """(rho(q), d rho(q) qd) of the encoder layers (Psi_l, b_l), outermost first: q, qd (..., N, n) -> (..., N, d).
    Psi_l (..., n_l, n_{l+1}) and b_l (..., n_l) may carry leading model dimensions (the fused path's K models)."""
    x, xd = q, qd
    for psi, b in zip(psis, biases, strict=True):
        y, dy = _ActivationWithSlope.apply((x - b[..., None, :]) @ psi, act, -1.0)
        x, xd = y, dy * (xd @ psi)
    return x, xd


def lift_jet(z: torch.Tensor, zd: torch.Tensor, phis: list, biases: list, act: SmoothLeakyActivation
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """(phi(z), d phi(z) zd) of the decoder layers (Phi_l, b_l), given outermost first: z, zd (..., N, d) ->
    (..., N, n), with leading model dimensions as :func:`reduce_jet`."""
    x, xd = z, zd
    for phi, b in zip(reversed(phis), reversed(biases), strict=True):
        y, dy = _ActivationWithSlope.apply(x, act, 1.0)
        pt = phi.transpose(-1, -2)
        fused_bias = torch.baddbmm(b[:, None, :], y, pt) if y.ndim == 3 else torch.addmm(b, y, pt)  # K models or one
        x, xd = fused_bias, (dy * xd) @ pt
    return x, xd


def _check(x: torch.Tensor, n: int, name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 2 or x.shape[-1] != n:
        raise ValueError(f"{name} must have shape (batch, {n}), got {tuple(x.shape)}")


class BiorthogonalAutoencoder(nn.Module):
    """Biorthogonal AE with dims (n, ..., d), e.g. (15, 12, 6, 3): outermost first, latent last.

    ``weights[i]`` is the stacked (Phi, Psi) pair of shape (2, dims[i], dims[i + 1]) on the
    :class:`~rolnn.core.geometry.BiorthogonalManifold`; ``biases[i]`` has shape (dims[i],).
    """

    def __init__(self, dims: tuple[int, ...] = (15, 12, 6, 3), t: float = math.pi / 10, seed: int = 0,
                 dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        dims = tuple(int(x) for x in dims)
        if len(dims) < 2 or any(a < b for a, b in zip(dims, dims[1:], strict=False)) or dims[-1] < 1:
            raise ValueError(f"dims must be non-increasing, e.g. (15, 12, 6, 3), got {dims}")
        self.dims = dims
        self.n, self.d = dims[0], dims[-1]
        self.act = SmoothLeakyActivation(t)
        self.manifold = BiorthogonalManifold()
        g = torch.Generator().manual_seed(seed)
        self.weights = nn.ParameterList(
            [geoopt.ManifoldParameter(biorthogonal_init(a, b, g, dtype), manifold=self.manifold)
             for a, b in zip(dims, dims[1:], strict=False)]
        )
        self.biases = nn.ParameterList([nn.Parameter(torch.zeros(a, dtype=dtype)) for a in dims[:-1]])

    def _pairs(self):
        for w, b in zip(self.weights, self.biases, strict=True):
            yield w[0], w[1], b

    # ------------------------------------------------------------------ maps
    def encode(self, q: torch.Tensor) -> torch.Tensor:
        """rho(q): (B, n) -> (B, d)."""
        _check(q, self.n, "q")
        x = q
        for _phi, psi, b in self._pairs():
            x = self.act.minus((x - b) @ psi)[0]
        return x

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """phi(z): (B, d) -> (B, n)."""
        _check(z, self.d, "z")
        x = z
        for phi, _psi, b in reversed(list(self._pairs())):
            x = self.act.plus(x)[0] @ phi.transpose(0, 1) + b
        return x

    # ------------------------------------------------------------------ forward-mode derivatives
    def encode_jet(self, q: torch.Tensor, qd: torch.Tensor | None = None, jacobian: bool = True,
                   qdd: torch.Tensor | None = None):
        """rho(q), d rho(q) (B, d, n) and, with qd, d rho qd and d2rho(q)[qd, qd] (B, d); with qdd as well, the
        last is the latent acceleration d rho qdd + d2rho(q)[qd, qd] of the curve (q, qd, qdd).

        Returns (z, J or None, zd or None, d2 (or zdd) or None)."""
        _check(q, self.n, "q")
        if qdd is not None and (qd is None or qdd.shape != q.shape):
            raise ValueError(f"qdd needs qd and the shape of q {tuple(q.shape)}, got "
                             f"{None if qdd is None else tuple(qdd.shape)}")
        x = q
        jac = torch.eye(self.n, dtype=q.dtype).expand(q.shape[0], self.n, self.n) if jacobian else None
        xd, xdd = (qd, torch.zeros_like(qd) if qdd is None else qdd) if qd is not None else (None, None)
        for _phi, psi, b in self._pairs():
            u = (x - b) @ psi
            x, dy, d2y = self.act.minus(u)
            if jac is not None:
                jac = dy[..., :, None] * (psi.transpose(0, 1) @ jac)
            if xd is not None:
                ud, udd = xd @ psi, xdd @ psi
                xd, xdd = dy * ud, d2y * ud * ud + dy * udd
        return x, jac, xd, xdd

    def decode_jet(self, z: torch.Tensor, zd: torch.Tensor | None = None, jacobian: bool = True):
        """phi(z), d phi(z) (B, n, d) and, with zd, d phi zd and d2phi(z)[zd, zd] (B, n)."""
        _check(z, self.d, "z")
        x = z
        jac = torch.eye(self.d, dtype=z.dtype).expand(z.shape[0], self.d, self.d) if jacobian else None
        xd, xdd = (zd, torch.zeros_like(zd)) if zd is not None else (None, None)
        for phi, _psi, b in reversed(list(self._pairs())):
            y, dy, d2y = self.act.plus(x)
            if jac is not None:
                jac = phi @ (dy[..., :, None] * jac)
            if xd is not None:
                xd, xdd = (dy * xd) @ phi.transpose(0, 1), (d2y * xd * xd + dy * xdd) @ phi.transpose(0, 1)
            x = y @ phi.transpose(0, 1) + b
        return x, jac, xd, xdd

    # ------------------------------------------------------------------ fast path (training)
    def reduce_fast(self, q: torch.Tensor, qd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(rho(q), d rho(q) qd), (B, n) -> (B, d): the first-order jet of :meth:`encode_jet` without the
        Jacobian and second-order terms, one autograd node per activation (:func:`reduce_jet`)."""
        pairs = list(self._pairs())
        return reduce_jet(q, qd, [p[1] for p in pairs], [p[2] for p in pairs], self.act)

    def lift_fast(self, z: torch.Tensor, zd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(phi(z), d phi(z) zd), (B, d) -> (B, n): the first-order jet of :meth:`decode_jet` (:func:`lift_jet`)."""
        pairs = list(self._pairs())
        return lift_jet(z, zd, [p[0] for p in pairs], [p[2] for p in pairs], self.act)

    def decode_with_slopes(self, z: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """phi(z) (B, n) and the activation slopes of each layer, for :meth:`pullback`."""
        x = z
        slopes = []
        for phi, _psi, b in reversed(list(self._pairs())):
            y, dy = _ActivationWithSlope.apply(x, self.act, 1.0)
            slopes.append(dy)
            x = torch.addmm(b, y, phi.transpose(0, 1))
        return x, slopes

    def pullback(self, slopes: list[torch.Tensor], tau: torch.Tensor) -> torch.Tensor:
        """d phi(z)^T tau (B, n) -> (B, d) by a reverse sweep over the slopes of :meth:`decode_with_slopes` at z:
        a vector-Jacobian product instead of the (B, n, d) Jacobian of :meth:`decode_jet`."""
        g = tau
        for (phi, _psi, _b), dy in zip(self._pairs(), reversed(slopes), strict=True):
            g = (g @ phi) * dy
        return g

    def encoder_jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """d rho(q): (B, n) -> (B, d, n)."""
        return self.encode_jet(q)[1]

    def decoder_jacobian(self, z: torch.Tensor) -> torch.Tensor:
        """d phi(z): (B, d) -> (B, n, d)."""
        return self.decode_jet(z)[1]

    def biorthogonality_error(self) -> float:
        """max over layers of |Psi^T Phi - I|."""
        errs = []
        with torch.no_grad():
            pairs = list(self._pairs())
        for phi, psi, _ in pairs:
            eye = torch.eye(phi.shape[1], dtype=phi.dtype)
            errs.append(float((psi.detach().transpose(0, 1) @ phi.detach() - eye).abs().max()))
        return max(errs)
