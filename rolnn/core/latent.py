"""Latent quantities of a trained RO-LNN for control, in float64: a torch reference implementation and a
closed-form numpy fast path for one state (the 1 kHz control step), which tests hold equal to 1e-10.

Both return, at an observed state (q, qd): z = rho(q), d rho(q) (d, n), zd = d rho qd, and the learned
latent M(z), C(z, zd) (Christoffel), D(z), g(z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from rolnn.core.geometry import divided_difference_exp, sym_index
from rolnn.core.model import ROLNN


@dataclass
class LatentTerms:
    z: np.ndarray
    drho: np.ndarray
    zd: np.ndarray
    M: np.ndarray
    C: np.ndarray
    D: np.ndarray
    g: np.ndarray


class TorchLatent:
    """Reference implementation through the torch model (float64)."""

    def __init__(self, model: ROLNN) -> None:
        if next(model.parameters()).dtype != torch.float64:
            raise ValueError("TorchLatent needs a float64 model: load it with ROLNN.load(..., dtype=torch.float64)")
        self.model = model
        self.n, self.d = model.n, model.d

    def __call__(self, q: np.ndarray, qd: np.ndarray) -> LatentTerms:
        with torch.no_grad():
            qt = torch.as_tensor(q, dtype=torch.float64)[None]
            qdt = torch.as_tensor(qd, dtype=torch.float64)[None]
            z, drho, zd, _ = self.model.ae.encode_jet(qt, qdt)
            lnn = self.model.lnn
            m, dm = lnn.mass_derivatives(z)
            cor = 0.5 * (torch.einsum("bijk,bk->bij", dm, zd) + torch.einsum("bikj,bk->bij", dm, zd)
                         - torch.einsum("bjki,bk->bij", dm, zd))
            out = LatentTerms(z[0].numpy(), drho[0].numpy(), zd[0].numpy(), m[0].numpy(), cor[0].numpy(),
                              lnn.damping(z)[0].numpy(), lnn.gravity(z)[0].numpy())
        if not all(np.isfinite(x).all() for x in (out.M, out.C, out.D, out.g, out.drho)):
            raise FloatingPointError(f"the latent model gave NaN/Inf terms at z = {out.z}")
        return out


def _softplus(a: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, a)


def _block_diag(*mats: np.ndarray) -> np.ndarray:
    rows, cols = sum(m.shape[0] for m in mats), sum(m.shape[1] for m in mats)
    out = np.zeros((rows, cols))
    r = c = 0
    for m in mats:
        out[r:r + m.shape[0], c:c + m.shape[1]] = m
        r, c = r + m.shape[0], c + m.shape[1]
    return out


class FastLatent:
    """Closed-form numpy evaluation for one state: layer-by-layer encoder Jacobian; the mass, damping and
    potential networks stacked into one block-diagonal MLP whose Jacobian gives dS_M/dz and g = dV/dz at
    once; the SPD exponential and its derivatives by eigen-decomposition and Daleckii-Krein."""

    def __init__(self, model: ROLNN) -> None:
        ae, lnn = model.ae, model.lnn
        self.n, self.d = model.n, model.d
        act = ae.act
        self._act = (act.a, act.c, act.alpha, act.beta, act.shift)
        with torch.no_grad():
            self.layers = [(w[1].double().numpy().T.copy(), b.double().numpy().copy())
                           for w, b in zip(ae.weights, ae.biases, strict=True)]
            # per layer: w = alpha Psi^T (x - b) + beta = A x + c0, and x_out = k1 w + k0 - r / a, so that
            # one matrix-vector product and a few vector operations remain on the hot path
            a_, c_, alpha, beta, shift = self._act
            self._fast_layers = [(alpha * psi_t, beta - alpha * (psi_t @ b), psi_t) for psi_t, b in self.layers]
            self._k1 = c_ / (a_ * alpha)
            self._k0 = shift - c_ * beta / (a_ * alpha)
            nets = [lnn.mass_net, lnn.damping_net, lnn.potential_net]
            n_layers = len(nets[0].layers)
            self.mlp = []
            for i in range(n_layers):
                ws = [net.layers[i].weight.double().numpy() for net in nets]
                bs = [net.layers[i].bias.double().numpy() for net in nets]
                w = np.concatenate(ws, axis=0) if i == 0 else _block_diag(*ws)
                self.mlp.append((w, np.concatenate(bs)))
        p = self.d * (self.d + 1) // 2
        self._split = (p, 2 * p)
        self.sym_idx = sym_index(self.d).numpy()

    def _encode(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, c, alpha, _, _ = self._act
        two_a, inv_a, c_a, alpha_a = 2 * a, 1 / a, c / a, alpha / a
        k1, k0 = self._k1, self._k0
        x, dys = q, []
        for amat, c0, _ in self._fast_layers:
            w = amat @ x + c0
            r = np.sqrt(w * w + two_a)
            x = k1 * w + k0 - inv_a * r
            dys.append(c_a - alpha_a * w / r)
        # d rho = diag(dy_L) Psi_L^T ... diag(dy_1) Psi_1^T, multiplied from the latent side: d rows carried
        # through the layers instead of n columns (the puppet's 351: ~10x fewer operations than forward mode)
        jac = None
        for (_, _, psi_t), dy in zip(reversed(self._fast_layers), reversed(dys), strict=True):
            jac = dy[:, None] * psi_t if jac is None else (jac * dy) @ psi_t
        return x, jac

    def _nets(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, jac = z, None
        for w, b in self.mlp[:-1]:
            a = w @ h + b
            h = _softplus(a)
            jac = (1.0 / (1.0 + np.exp(-a)))[:, None] * (w if jac is None else w @ jac)
        w, b = self.mlp[-1]
        return w @ h + b, w @ jac

    def __call__(self, q: np.ndarray, qd: np.ndarray) -> LatentTerms:
        # states far outside the data (a diverging loop) are refused before they overflow: |q| is metres and
        # radians, |z| of the trained models is O(1)-O(10)
        if not np.abs(q).max() < 1e3:
            raise FloatingPointError(f"the state is far outside the training data (max |q| = {np.abs(q).max():.3g})")
        z, drho = self._encode(q)
        if not np.abs(z).max() < 1e2:
            raise FloatingPointError(f"the latent state is far outside the training data (z = {z})")
        zd = drho @ qd
        out, jac = self._nets(z)
        p1, p2 = self._split
        idx = self.sym_idx
        s, sd = out[idx], out[idx + p1]
        ds = np.moveaxis(jac[idx], -1, 0)  # (d, d, d): ds[k] = dS/dz_k
        lam, u = np.linalg.eigh(s)
        m = (u * np.exp(lam)) @ u.T
        dm = u @ (divided_difference_exp(lam) * (u.T @ ds @ u)) @ u.T  # dm[k] = dM/dz_k
        t = dm @ zd  # t[k, i] = sum_j dM_ij/dz_k zd_j
        d = self.d
        cor = 0.5 * ((zd @ dm.reshape(d, d * d)).reshape(d, d) + t.T - t)  # Christoffel, sum over k first
        lam_d, u_d = np.linalg.eigh(sd)
        damp = (u_d * np.exp(lam_d)) @ u_d.T
        g = jac[p2]
        if not math.isfinite(float(cor.sum() + damp.sum() + g.sum() + drho.sum())):  # cor carries M's inf/nan
            raise FloatingPointError(f"the latent model gave NaN/Inf terms at z = {z}: the state is far outside "
                                     "the training data (a diverging closed loop?)")
        return LatentTerms(z, drho, zd, m, cor, damp, g)

    def batch(self, q: np.ndarray, qd: np.ndarray) -> tuple[LatentTerms, np.ndarray]:
        """The terms of :meth:`__call__` at K states at once (q, qd (K, n)): LatentTerms with a leading K on every
        field (z (K, d), drho (K, d, n), M (K, d, d), ...) and ``ok`` (K,) bool. A row whose state is far outside
        the data or whose terms are not finite (what :meth:`__call__` raises for) is not ok, its terms NaN; the
        other rows equal the one-state numbers to round-off (the batched closed loop of several trials)."""
        q = np.asarray(q, dtype=np.float64)
        qd = np.asarray(qd, dtype=np.float64)
        with np.errstate(all="ignore"):
            ok = np.all(np.isfinite(q), axis=-1) & (np.abs(q).max(axis=-1) < 1e3) & np.all(np.isfinite(qd), axis=-1)
            q = np.where(ok[:, None], q, 0.0)
            qd = np.where(ok[:, None], qd, 0.0)
            a, c, alpha, _, _ = self._act
            two_a, inv_a, c_a, alpha_a = 2 * a, 1 / a, c / a, alpha / a
            # Jacobians kept tangent-major, (K, n, width): each layer's product is one (K n, width) matrix product
            k_, n_ = q.shape
            x, jac_t = q, None
            for amat, c0, psi_t in self._fast_layers:
                w = x @ amat.T + c0
                r = np.sqrt(w * w + two_a)
                x = self._k1 * w + self._k0 - inv_a * r
                dy = c_a - alpha_a * w / r
                prod = psi_t.T[None] if jac_t is None else (jac_t.reshape(-1, psi_t.shape[1]) @ psi_t.T
                                                            ).reshape(k_, n_, -1)
                jac_t = dy[:, None, :] * prod
            z, drho = x, np.swapaxes(jac_t, -1, -2)
            ok &= np.abs(z).max(axis=-1) < 1e2
            z = np.where(ok[:, None], z, 0.0)
            zd = (drho @ qd[:, :, None])[:, :, 0]
            d_ = z.shape[1]
            h, jn_t = z, None
            for w, b in self.mlp[:-1]:
                pre = h @ w.T + b
                h = _softplus(pre)
                prod = w.T[None] if jn_t is None else (jn_t.reshape(-1, w.shape[1]) @ w.T).reshape(k_, d_, -1)
                jn_t = (1.0 / (1.0 + np.exp(-pre)))[:, None, :] * prod
            w, b = self.mlp[-1]
            out = h @ w.T + b
            jn = np.swapaxes((jn_t.reshape(-1, w.shape[1]) @ w.T).reshape(k_, d_, -1), -1, -2)  # (K, out, d)
            p1, p2 = self._split
            idx = self.sym_idx
            sm, sd = out[:, idx], out[:, idx + p1]
            ds = np.moveaxis(jn[:, idx], -1, 1)  # (K, d, d, d): ds[:, k] = dS/dz_k
            lam, u = np.linalg.eigh(sm)
            ut = np.swapaxes(u, -1, -2)
            m = (u * np.exp(lam)[:, None, :]) @ ut
            dm = u[:, None] @ (divided_difference_exp(lam)[:, None] * (ut[:, None] @ ds @ u[:, None])) @ ut[:, None]
            t = np.einsum("bkij,bj->bki", dm, zd)
            cor = 0.5 * (np.einsum("bk,bkij->bij", zd, dm) + np.swapaxes(t, -1, -2) - t)
            lam_d, u_d = np.linalg.eigh(sd)
            damp = (u_d * np.exp(lam_d)[:, None, :]) @ np.swapaxes(u_d, -1, -2)
            g = jn[:, p2]
            ok &= np.isfinite(cor.sum(axis=(1, 2)) + damp.sum(axis=(1, 2)) + g.sum(axis=1) + drho.sum(axis=(1, 2)))
        bad = ~ok
        for arr in (z, drho, zd, m, cor, damp, g):
            arr[bad] = np.nan
        return LatentTerms(z, drho, zd, m, cor, damp, g), ok


def encode_reference(model: ROLNN, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latent reference (Sec. method_part1_control): z_d = rho(q_d), zd_d = d rho qd_d,
    zdd_d = d rho qdd_d + d2rho[qd_d, qd_d]; batched (T, n) -> (T, d) each."""
    dtype = next(model.parameters()).dtype
    with torch.no_grad():
        qt = torch.tensor(np.asarray(q), dtype=dtype).reshape(-1, model.n)
        qdt = torch.tensor(np.asarray(qd), dtype=dtype).reshape(-1, model.n)
        qddt = torch.tensor(np.asarray(qdd), dtype=dtype).reshape(-1, model.n)
        z, drho, zd, d2 = model.ae.encode_jet(qt, qdt)
        zdd = (drho @ qddt[..., None])[..., 0] + d2
    return z.double().numpy(), zd.double().numpy(), zdd.double().numpy()
