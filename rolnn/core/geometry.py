"""Geometry: the biorthogonal manifold, SPD matrix exponentials and their derivatives, and the
M-orthogonal projection quantities of paper Sec. method_part1_latent_convergence_analysis.

Torch functions broadcast over leading batch dimensions.
"""

from __future__ import annotations

import math

import geoopt
import numpy as np
import torch


# ----------------------------------------------------------------------------- biorthogonal manifold
class BiorthogonalManifold(geoopt.Manifold):
    """Pairs (Phi, Psi) of n x k matrices with Psi^T Phi = I_k, stored stacked as one (2, n, k) tensor.

    Embedded in R^{2 x n x k} with the Euclidean metric (DESIGN section 4):
    tangent space at (Phi, Psi): (X, Y) with Psi^T X + Y^T Phi = 0; orthogonal projection
    (X - Psi A, Y - Phi A^T) with A solving the Sylvester equation Psi^T Psi A + A Phi^T Phi = Psi^T X + Y^T Phi;
    retraction ((Phi + X)[(Psi + Y)^T (Phi + X)]^-1, Psi + Y); transport by projection.
    """

    name = "Biorthogonal"
    ndim = 3
    reversible = False

    def __init__(self) -> None:
        super().__init__()

    @staticmethod
    def split(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return x[..., 0, :, :], x[..., 1, :, :]

    @staticmethod
    def join(phi: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        return torch.stack([phi, psi], dim=-3)

    def _check_shape(self, shape: tuple[int, ...], name: str) -> tuple[bool, str | None]:
        ok = len(shape) >= 3 and shape[-3] == 2 and shape[-2] >= shape[-1]
        return ok, None if ok else f"`{name}` must have shape (..., 2, n, k) with n >= k, got {tuple(shape)}"

    def _check_point_on_manifold(self, x: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5):
        phi, psi = self.split(x)
        eye = torch.eye(phi.shape[-1], dtype=x.dtype, device=x.device)
        ok = torch.allclose(psi.transpose(-1, -2) @ phi, eye, atol=atol, rtol=rtol)
        return ok, None if ok else "Psi^T Phi != I"

    def _check_vector_on_tangent(self, x: torch.Tensor, u: torch.Tensor, *, atol: float = 1e-5, rtol: float = 1e-5):
        phi, psi = self.split(x)
        du, dv = self.split(u)
        res = psi.transpose(-1, -2) @ du + dv.transpose(-1, -2) @ phi
        ok = torch.allclose(res, torch.zeros_like(res), atol=atol, rtol=rtol)
        return ok, None if ok else "Psi^T X + Y^T Phi != 0"

    def projx(self, x: torch.Tensor) -> torch.Tensor:
        """A point on the manifold: (Phi (Psi^T Phi)^-1, Psi)."""
        phi, psi = self.split(x)
        gram = psi.transpose(-1, -2) @ phi
        return self.join(torch.linalg.solve(gram.transpose(-1, -2), phi.transpose(-1, -2)).transpose(-1, -2), psi)

    def proju(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        phi, psi = self.split(x)
        du, dv = self.split(u)
        p = psi.transpose(-1, -2) @ psi
        q = phi.transpose(-1, -2) @ phi
        r = psi.transpose(-1, -2) @ du + dv.transpose(-1, -2) @ phi
        a = solve_sylvester_spd(p, q, r)
        return self.join(du - psi @ a, dv - phi @ a.transpose(-1, -2))

    egrad2rgrad = proju

    def inner(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor | None = None, *, keepdim: bool = False):
        if v is None:
            v = u
        return (u * v).sum(dim=(-3, -2, -1), keepdim=keepdim)

    def retr(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        phi, psi = self.split(x + u)
        gram = psi.transpose(-1, -2) @ phi
        return self.join(torch.linalg.solve(gram.transpose(-1, -2), phi.transpose(-1, -2)).transpose(-1, -2), psi)

    expmap = retr

    def transp(self, x: torch.Tensor, y: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return self.proju(y, v)

    def retr_transp(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = self.retr(x, u)
        return y, self.proju(y, v)

    expmap_transp = retr_transp

    def random_naive(self, *size, dtype=None, device=None) -> torch.Tensor:  # pragma: no cover - geoopt API
        n, k = size[-2], size[-1]
        return biorthogonal_init(n, k, generator=None, dtype=dtype or torch.get_default_dtype())

    random = random_naive


def solve_sylvester_spd(p: torch.Tensor, q: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """Solve P A + A Q = R for symmetric positive definite P, Q (k x k) by diagonalising both."""
    lp, up = torch.linalg.eigh(p)
    lq, uq = torch.linalg.eigh(q)
    rt = up.transpose(-1, -2) @ r @ uq
    at = rt / (lp[..., :, None] + lq[..., None, :])
    return up @ at @ uq.transpose(-1, -2)


def biorthogonal_init(n: int, k: int, generator: torch.Generator | None = None,
                      dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Paper init (App. datasets-models-pendulum): O Haar-random orthogonal n x n, Phi = Psi = O[:, :k]."""
    a = torch.randn(n, n, generator=generator, dtype=torch.float64)
    o, r = torch.linalg.qr(a)
    o = o * torch.sign(torch.diagonal(r))
    block = o[:, :k].to(dtype)
    return torch.stack([block, block.clone()])


# ----------------------------------------------------------------------------- SPD helpers
def sym(a: torch.Tensor) -> torch.Tensor:
    """Symmetric part (A + A^T) / 2 of (..., d, d)."""
    return 0.5 * (a + a.transpose(-1, -2))


_SYM_INDEX: dict[int, torch.Tensor] = {}


def sym_index(d: int) -> torch.Tensor:
    """(d, d) map from matrix entry to its index in the row-wise upper-triangle vector."""
    if d not in _SYM_INDEX:
        iu = torch.triu_indices(d, d)
        idx = torch.empty(d, d, dtype=torch.long)
        idx[iu[0], iu[1]] = torch.arange(iu.shape[1])
        idx[iu[1], iu[0]] = torch.arange(iu.shape[1])
        _SYM_INDEX[d] = idx
    return _SYM_INDEX[d]


def vec_to_sym(v: torch.Tensor, d: int, dim: int = -1) -> torch.Tensor:
    """Entries (d (d + 1) / 2, along ``dim``) -> symmetric (d, d) in their place, from the row-wise upper
    triangle. E.g. (B, p) -> (B, d, d) and, with dim=-2, a Jacobian (B, p, k) -> (B, d, d, k)."""
    dim = dim % v.ndim
    if v.shape[dim] != d * (d + 1) // 2:
        raise ValueError(f"expected {d * (d + 1) // 2} entries for a {d} x {d} symmetric matrix, got {v.shape[dim]}")
    out = torch.index_select(v, dim, sym_index(d).reshape(-1))
    return out.reshape(v.shape[:dim] + (d, d) + v.shape[dim + 1:])


def expm_taylor(s: torch.Tensor, e: torch.Tensor | None = None, degree: int | None = None
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """expm(S) (..., d, d) and, for directions E (..., m, d, d), the Frechet derivatives L(S, E_i)
    (..., m, d, d). The derivatives come from the block identity
    expm([[S, E_1 .. E_m], [0, S, ..], [0, .., S]]) = [[expm S, L(S, E_1) .. L(S, E_m)], ..], and the exponential
    from a truncated Taylor series with scaling and squaring: batched small products are far cheaper than
    ``torch.linalg.matrix_exp`` here. Degree 8 for float32, 14 for float64 once |A / 2^k| <= 1/2 (truncation
    below the working precision). Differentiable; tested against ``torch.linalg.matrix_exp``."""
    if degree is None:
        degree = 14 if s.dtype == torch.float64 else 8
    d = s.shape[-1]
    if e is not None:
        m = e.shape[-3]
        # L is linear in E: normalise each direction so that it does not inflate the scaling
        with torch.no_grad():
            c = e.detach().abs().sum(dim=-2).amax(dim=-1).clamp_min(1e-30)[..., None, None]
        zero = torch.zeros_like(s)
        en = e / c
        rows = [torch.cat([s, *en.unbind(-3)], dim=-1)]
        for i in range(m):
            rows.append(torch.cat([zero] * (i + 1) + [s] + [zero] * (m - 1 - i), dim=-1))
        x = _expm_taylor_plain(torch.cat(rows, dim=-2), degree)
        return x[..., :d, :d], x[..., :d, d:].reshape(s.shape[:-2] + (d, m, d)).transpose(-3, -2) * c
    return _expm_taylor_plain(s, degree), None


def _expm_taylor_plain(a: torch.Tensor, degree: int) -> torch.Tensor:
    with torch.no_grad():
        norm = float(a.detach().abs().sum(dim=-2).max()) if a.numel() else 0.0  # max 1-norm
    if not math.isfinite(norm):
        raise FloatingPointError("expm of a matrix with NaN/Inf entries")
    k = max(0, min(40, math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    a = a * 2.0**-k
    eye = torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
    term = a
    x = eye + a
    for j in range(2, degree + 1):
        term = term @ a / j
        x = x + term
    for _ in range(k):
        x = x @ x
    return x


def expm_frechet(s: torch.Tensor, e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(expm(S), L(S, E)) with L the Frechet derivative, by the block identity
    expm([[S, E], [0, S]]) = [[expm S, L(S, E)], [0, expm S]]. S (..., d, d), E (..., d, d)."""
    s, e = torch.broadcast_tensors(s, e)
    d = s.shape[-1]
    top = torch.cat([s, e], dim=-1)
    bottom = torch.cat([torch.zeros_like(s), s], dim=-1)
    big = torch.linalg.matrix_exp(torch.cat([top, bottom], dim=-2))
    return big[..., :d, :d], big[..., :d, d:]


def divided_difference_exp(lam: np.ndarray) -> np.ndarray:
    """F_ij = (e^li - e^lj) / (li - lj), = e^li on the diagonal, computed as e^lj expm1(x) / x with
    x = li - lj (series 1 + x/2 + x^2/6 for |x| < 1e-5): accurate when eigenvalues nearly coincide."""
    x = lam[..., :, None] - lam[..., None, :]
    small = np.abs(x) < 1e-5
    phi = np.where(small, 1.0 + x * (0.5 + x / 6.0), np.expm1(x) / np.where(small, 1.0, x))
    return np.exp(lam)[..., None, :] * phi


def expm_frechet_dk(s: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Frechet derivative of expm at symmetric S in direction E by Daleckii-Krein (float64 numpy):
    with S = U diag(l) U^T, L(S, E) = U (F o (U^T E U)) U^T, F the divided differences of exp."""
    lam, u = np.linalg.eigh(sym_np(s))
    ut = np.swapaxes(u, -1, -2)
    return u @ (divided_difference_exp(lam) * (ut @ e @ u)) @ ut


def sym_np(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


# ----------------------------------------------------------------------------- M-orthogonal projection
def m_orthogonal_inverse(dphi: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Eq. riemannian_pseudoinverse_of_embedding: dphi^{+,M} = (dphi^T M dphi)^-1 dphi^T M.
    dphi (..., n, d), mass (..., n, n) -> (..., d, n)."""
    dphit_m = np.swapaxes(dphi, -1, -2) @ mass
    return np.linalg.solve(dphit_m @ dphi, dphit_m)


def projection(dphi: np.ndarray, drho: np.ndarray) -> np.ndarray:
    """P = dphi drho, (..., n, d) x (..., d, n) -> (..., n, n); idempotent when drho dphi = I."""
    return dphi @ drho


def riemannian_angle(p: np.ndarray, qd: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Eq. riemannian_angle_between_image_and_nullspace: the M-angle alpha in [0, pi/2] between the
    projected velocity P qd and its nullspace part qd - P qd. p (..., n, n), qd (..., n) -> (...,)."""
    qt = (p @ qd[..., None])[..., 0]
    qn = qd - qt
    mq = (mass @ qn[..., None])[..., 0]
    ip = np.abs(np.sum(qt * mq, axis=-1))
    nt = np.sqrt(np.einsum("...i,...ij,...j->...", qt, mass, qt))
    nn = np.sqrt(np.einsum("...i,...ij,...j->...", qn, mass, qn))
    return np.arccos(np.clip(ip / (nt * nn), 0.0, 1.0))
