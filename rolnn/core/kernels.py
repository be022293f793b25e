"""Compiled (numba) kernels of the training fast path: the latent acceleration of the LNN from its network
outputs, forward and closed-form backward, one state at a time in float64.

Per state, with S = U diag(l) U^T (cyclic Jacobi, accurate to round-off) and S_D likewise:
M = expm(S), M^-1 = U diag(e^-l) U^T, Frechet derivatives L(S, E) = U (F o U^T E U) U^T with F the divided
differences of exp (Daleckii-Krein), and the adjoint of the second derivative of expm by the second divided
differences. Called by :class:`rolnn.core.lagrangian.LatentAccelerationNode`; the same formulas as
:meth:`rolnn.core.lagrangian.LatentLNN.terms` and ``acceleration(reference=True)``, which the tests compare against.
Compiled on first use and cached next to this file (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

_SERIES_GAP = 0.1


@njit(cache=True, error_model="numpy")
def _jacobi(a: np.ndarray, lam: np.ndarray, u: np.ndarray) -> None:
    """Eigen-decomposition of the symmetric matrix ``a`` (overwritten) by cyclic Jacobi: a = u diag(lam) u^T."""
    d = a.shape[0]
    for i in range(d):
        for j in range(d):
            u[i, j] = 1.0 if i == j else 0.0
    fro = 0.0
    for i in range(d):
        for j in range(d):
            fro += a[i, j] * a[i, j]
    for _sweep in range(60):
        off = 0.0
        for p in range(d - 1):
            for q in range(p + 1, d):
                off += a[p, q] * a[p, q]
        if off <= 1e-31 * fro:
            break
        for p in range(d - 1):
            for q in range(p + 1, d):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(d):
                    akp = a[k, p]
                    akq = a[k, q]
                    a[k, p] = c * akp - s * akq
                    a[k, q] = s * akp + c * akq
                for k in range(d):
                    apk = a[p, k]
                    aqk = a[q, k]
                    a[p, k] = c * apk - s * aqk
                    a[q, k] = s * apk + c * aqk
                for k in range(d):
                    ukp = u[k, p]
                    ukq = u[k, q]
                    u[k, p] = c * ukp - s * ukq
                    u[k, q] = s * ukp + c * ukq
    for i in range(d):
        lam[i] = a[i, i]


@njit(cache=True, error_model="numpy")
def _dd2_series(x: float, y: float, z: float) -> float:
    """exp[x, y, z] for a narrow triple (spread <= 0.1, where the recursion over f1 would cancel): the series
    exp(mu) sum_n h_n / (n + 2)! about the mean mu, h_n the complete homogeneous polynomials of the deviations."""
    mu = (x + y + z) / 3.0
    a = x - mu
    b = y - mu
    c = z - mu
    e2 = a * b + b * c + c * a
    e3 = a * b * c
    e22 = e2 * e2
    return math.exp(mu) * (0.5 - e2 / 24.0 + e3 / 120.0 + e22 / 720.0 - e2 * e3 / 2520.0
                           + (e3 * e3 - e22 * e2) / 40320.0 + e22 * e3 / 120960.0)


@njit(cache=True, error_model="numpy")
def _divided_differences(lam: np.ndarray, f1: np.ndarray) -> None:
    """f1[i, j] = exp[l_i, l_j] (symmetric): (e^li - e^lj) / (li - lj) with one exp per eigenvalue where
    |li - lj| > 1e-3 (relative error < 1e-12 in float64), the sinh series about the mean below."""
    d = lam.shape[0]
    for i in range(d):
        f1[i, i] = math.exp(lam[i])
    for i in range(d):
        for j in range(i + 1, d):
            x = lam[i] - lam[j]
            if abs(x) > 1e-3:
                val = (f1[i, i] - f1[j, j]) / x
            else:
                h2 = 0.25 * x * x
                val = math.exp(0.5 * (lam[i] + lam[j])) * (1.0 + h2 * (1.0 / 6.0 + h2 / 120.0))
            f1[i, j] = val
            f1[j, i] = val


@njit(cache=True, error_model="numpy")
def _second_divided_differences(lam: np.ndarray, f1: np.ndarray, t2: np.ndarray) -> None:
    """t2[i, j, k] = exp[l_i, l_j, l_k] (symmetric), from f1 for triples wider than 0.1, else by the series."""
    d = lam.shape[0]
    for i in range(d):
        for j in range(i, d):
            for k in range(j, d):
                # sort the three indices by eigenvalue
                a, b, c = i, j, k
                if lam[a] < lam[b]:
                    a, b = b, a
                if lam[b] < lam[c]:
                    b, c = c, b
                if lam[a] < lam[b]:
                    a, b = b, a
                gap = lam[a] - lam[c]
                if gap > _SERIES_GAP:
                    val = (f1[a, b] - f1[b, c]) / gap
                else:
                    val = _dd2_series(lam[a], lam[b], lam[c])
                t2[i, j, k] = val
                t2[i, k, j] = val
                t2[j, i, k] = val
                t2[j, k, i] = val
                t2[k, i, j] = val
                t2[k, j, i] = val


@njit(cache=True, error_model="numpy")
def _to_eig(u: np.ndarray, x: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """out = u^T x u."""
    d = u.shape[0]
    for i in range(d):
        for j in range(d):
            acc = 0.0
            for k in range(d):
                acc += x[i, k] * u[k, j]
            tmp[i, j] = acc
    for i in range(d):
        for j in range(d):
            acc = 0.0
            for k in range(d):
                acc += u[k, i] * tmp[k, j]
            out[i, j] = acc


@njit(cache=True, error_model="numpy")
def _from_eig(u: np.ndarray, x: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """out = u x u^T."""
    d = u.shape[0]
    for i in range(d):
        for j in range(d):
            acc = 0.0
            for k in range(d):
                acc += x[i, k] * u[j, k]
            tmp[i, j] = acc
    for i in range(d):
        for j in range(d):
            acc = 0.0
            for k in range(d):
                acc += u[i, k] * tmp[k, j]
            out[i, j] = acc


@njit(cache=True, error_model="numpy")
def _eig_warm(x: np.ndarray, u0: np.ndarray, warm: bool, a: np.ndarray, v: np.ndarray, tmp: np.ndarray,
              lam: np.ndarray, u: np.ndarray) -> None:
    """x = u diag(lam) u^T. With ``warm``, Jacobi runs on u0^T x u0 (nearly diagonal when u0 diagonalises a nearby
    matrix, as at the next RK4 stage: two or three sweeps instead of six or seven) and u = u0 v."""
    d = x.shape[0]
    if not warm:
        a[:, :] = x
        _jacobi(a, lam, u)
        return
    _to_eig(u0, x, a, tmp)
    for i in range(d):  # symmetrise the round-off
        for j in range(i + 1, d):
            m = 0.5 * (a[i, j] + a[j, i])
            a[i, j] = m
            a[j, i] = m
    _jacobi(a, lam, v)
    for i in range(d):
        for j in range(d):
            acc = 0.0
            for k in range(d):
                acc += u0[i, k] * v[k, j]
            u[i, j] = acc


@njit(cache=True, error_model="numpy")
def _unpack(b, idx, vm, jm, vd, s_loc, ds_loc, sd_loc):  # noqa: ANN001, ANN202
    """S, dS/dz (ds_loc[i, j, k] = dS_ij / dz_k) and S_D of state b from the packed upper triangles."""
    d = idx.shape[0]
    for i in range(d):
        for j in range(d):
            t = idx[i, j]
            s_loc[i, j] = vm[b, t]
            sd_loc[i, j] = vd[b, t]
            for k in range(d):
                ds_loc[i, j, k] = jm[k, b, t]


@njit(cache=True, error_model="numpy")
def _forward_range(start, stop, idx, vm, jm, vd, g, zd, tau, has_tau, lam, u, lam_d, u_d, out,  # noqa: ANN001, ANN202
                   u0, u0_d, warm):
    d = zd.shape[1]
    s_loc = np.empty((d, d))
    sd_loc = np.empty((d, d))
    ds = np.empty((d, d, d))
    vv = np.empty((d, d))
    a = np.empty((d, d))
    f1 = np.empty((d, d))
    e1 = np.empty((d, d))
    e1h = np.empty((d, d))
    l2h = np.empty((d, d))
    l2 = np.empty((d, d))
    tmp = np.empty((d, d))
    v = np.empty(d)
    vec = np.empty(d)
    r = np.empty(d)
    for b in range(start, stop):
        _unpack(b, idx, vm, jm, vd, s_loc, ds, sd_loc)
        _eig_warm(s_loc, u0[b], warm, a, vv, tmp, lam[b], u[b])
        _eig_warm(sd_loc, u0_d[b], warm, a, vv, tmp, lam_d[b], u_d[b])
        ub = u[b]
        lb = lam[b]
        _divided_differences(lb, f1)
        for i in range(d):
            acc = 0.0
            for k in range(d):
                acc += ub[k, i] * zd[b, k]
            v[i] = acc
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for k in range(d):
                    acc += ds[i, j, k] * zd[b, k]
                e1[i, j] = acc
        _to_eig(ub, e1, e1h, tmp)
        for i in range(d):
            for j in range(d):
                l2h[i, j] = f1[i, j] * v[i] * v[j]
        _from_eig(ub, l2h, l2, tmp)
        # C zd = U (F o e1h) v - 1/2 h,  h_k = <dS_k, L(S, zd zd^T)>
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += f1[i, j] * e1h[i, j] * v[j]
            vec[i] = acc
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += ub[i, j] * vec[j]
            hk = 0.0
            for p in range(d):
                for q in range(d):
                    hk += ds[p, q, i] * l2[p, q]
            r[i] = (tau[b, i] if has_tau else 0.0) - g[b, i] - (acc - 0.5 * hk)
        # - D zd
        udb = u_d[b]
        for i in range(d):
            acc = 0.0
            for k in range(d):
                acc += udb[k, i] * zd[b, k]
            vec[i] = math.exp(lam_d[b, i]) * acc
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += udb[i, j] * vec[j]
            r[i] -= acc
        # zdd = U diag(e^-l) U^T r
        for i in range(d):
            acc = 0.0
            for k in range(d):
                acc += ub[k, i] * r[k]
            vec[i] = math.exp(-lb[i]) * acc
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += ub[i, j] * vec[j]
            out[b, i] = acc


@njit(cache=True, error_model="numpy")
def _backward_range(start, stop, idx, jm, zd, lam, u, lam_d, u_d, acc_out, a_bar,  # noqa: ANN001, ANN202
                    grad_vm, grad_jm, grad_vd, grad_g, grad_zd, grad_tau):
    d = zd.shape[1]
    ds = np.empty((d, d, d))
    grad_ds = np.empty((d, d, d))
    g_s = np.empty((d, d))
    g_sd = np.empty((d, d))
    f1 = np.empty((d, d))
    f1d = np.empty((d, d))
    e1 = np.empty((d, d))
    e1h = np.empty((d, d))
    l1h = np.empty((d, d))
    l2h = np.empty((d, d))
    l2 = np.empty((d, d))
    tmp = np.empty((d, d))
    mat = np.empty((d, d))
    sbar_h = np.empty((d, d))
    l1bar_h = np.empty((d, d))
    e1bar = np.empty((d, d))
    l2bar = np.empty((d, d))
    l2bar_h = np.empty((d, d))
    e2bar_h = np.empty((d, d))
    t2 = np.empty((d, d, d))
    v = np.empty(d)
    wh = np.empty(d)
    w = np.empty(d)
    ah = np.empty(d)
    wd = np.empty(d)
    vd = np.empty(d)
    vec = np.empty(d)
    p = grad_vm.shape[1]
    for b in range(start, stop):
        for i in range(d):
            for j in range(d):
                t = idx[i, j]
                for k in range(d):
                    ds[i, j, k] = jm[k, b, t]
        ub = u[b]
        lb = lam[b]
        udb = u_d[b]
        ldb = lam_d[b]
        _divided_differences(lb, f1)
        _divided_differences(ldb, f1d)
        _second_divided_differences(lb, f1, t2)
        for i in range(d):
            acc = 0.0
            acc2 = 0.0
            acc3 = 0.0
            for k in range(d):
                acc += ub[k, i] * zd[b, k]
                acc2 += ub[k, i] * a_bar[b, k]
                acc3 += ub[k, i] * acc_out[b, k]
            v[i] = acc
            wh[i] = math.exp(-lb[i]) * acc2
            ah[i] = acc3
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += ub[i, j] * wh[j]
            w[i] = acc
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for k in range(d):
                    acc += ds[i, j, k] * zd[b, k]
                e1[i, j] = acc
        _to_eig(ub, e1, e1h, tmp)
        for i in range(d):
            for j in range(d):
                l1h[i, j] = f1[i, j] * e1h[i, j]
                l2h[i, j] = f1[i, j] * v[i] * v[j]
        _from_eig(ub, l2h, l2, tmp)
        # damping: D_bar = -w zd^T
        for i in range(d):
            acc = 0.0
            acc2 = 0.0
            for k in range(d):
                acc += udb[k, i] * w[k]
                acc2 += udb[k, i] * zd[b, k]
            wd[i] = acc
            vd[i] = acc2
        for i in range(d):
            for j in range(d):
                mat[i, j] = -f1d[i, j] * wd[i] * vd[j]
        _from_eig(udb, mat, g_sd, tmp)
        for i in range(d):
            vec[i] = math.exp(ldb[i]) * wd[i]
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += udb[i, j] * vec[j]
            grad_zd[b, i] = -acc
        # M from zdd = M^-1 r: M_bar = -w zdd^T; C zd = L1 zd - h / 2 with cotangent -w
        for i in range(d):
            for j in range(d):
                sbar_h[i, j] = -f1[i, j] * wh[i] * ah[j]
                l1bar_h[i, j] = -wh[i] * v[j]
                mat[i, j] = f1[i, j] * l1bar_h[i, j]
        _from_eig(ub, mat, e1bar, tmp)
        for i in range(d):  # grad_zd += U (l1h^T (-wh))
            acc = 0.0
            for j in range(d):
                acc -= l1h[j, i] * wh[j]
            vec[i] = acc
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += ub[i, j] * vec[j]
            grad_zd[b, i] += acc
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for k in range(d):
                    hb = 0.5 * w[k]
                    grad_ds[i, j, k] = l2[i, j] * hb + e1bar[i, j] * zd[b, k]
                    acc += ds[i, j, k] * hb
                l2bar[i, j] = acc
        _to_eig(ub, l2bar, l2bar_h, tmp)
        for i in range(d):
            for j in range(d):
                e2bar_h[i, j] = f1[i, j] * l2bar_h[i, j]
        # second-order adjoints: X(E, G)_ab = sum_k T_kab E_ka G_kb + T_abk E_bk G_ak, for (e1h, l1bar_h) and
        # (v v^T, l2bar_h)
        for a_ in range(d):
            for c_ in range(d):
                acc = 0.0
                for k in range(d):
                    acc += t2[k, a_, c_] * (e1h[k, a_] * l1bar_h[k, c_] + v[k] * v[a_] * l2bar_h[k, c_]
                                            + e1h[c_, k] * l1bar_h[a_, k] + v[c_] * v[k] * l2bar_h[a_, k])
                sbar_h[a_, c_] += acc
        _from_eig(ub, sbar_h, g_s, tmp)
        # E1 = sum_k dS_k zd_k: grad_zd_k += <E1_bar, dS_k>;  E2 = zd zd^T: grad_zd += U (e2bar_h + e2bar_h^T) v
        for k in range(d):
            acc = 0.0
            for i in range(d):
                for j in range(d):
                    acc += e1bar[i, j] * ds[i, j, k]
            grad_zd[b, k] += acc
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += (e2bar_h[i, j] + e2bar_h[j, i]) * v[j]
            vec[i] = acc
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += ub[i, j] * vec[j]
            grad_zd[b, i] += acc
        for i in range(d):
            grad_g[b, i] = -w[i]
            grad_tau[b, i] = w[i]
        # adjoint of the symmetric fill: each packed entry collects its (i, j) and (j, i) cotangents
        for t in range(p):
            grad_vm[b, t] = 0.0
            grad_vd[b, t] = 0.0
            for k in range(d):
                grad_jm[k, b, t] = 0.0
        for i in range(d):
            for j in range(d):
                t = idx[i, j]
                grad_vm[b, t] += g_s[i, j]
                grad_vd[b, t] += g_sd[i, j]
                for k in range(d):
                    grad_jm[k, b, t] += grad_ds[i, j, k]


_CHUNK = 64


@njit(cache=True, parallel=True, error_model="numpy")
def latent_acceleration_forward(idx, vm, jm, vd, g, zd, tau, has_tau, lam, u, lam_d, u_d, out,  # noqa: ANN001, ANN201
                                u0, u0_d, warm):
    """zdd (B, d) into ``out``; the eigen-decompositions of S and S_D into lam, u, lam_d, u_d (kept for the
    backward). The networks' packed outputs: vm, vd (B, p) the upper triangles of S and S_D (``idx`` (d, d) maps
    an entry to its index), jm (d, B, p) their derivatives d/dz_k; g, zd, tau (B, d) (tau ignored unless
    ``has_tau``). With ``warm``, u0 and u0_d (eigenvectors of the previous RK4 stage) start the Jacobi
    iterations. Chunks of states run in parallel on numba's threads (set by the caller)."""
    bsz = zd.shape[0]
    n_chunks = (bsz + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        _forward_range(c * _CHUNK, min(bsz, (c + 1) * _CHUNK), idx, vm, jm, vd, g, zd, tau, has_tau, lam, u,
                       lam_d, u_d, out, u0, u0_d, warm)


@njit(cache=True, parallel=True, error_model="numpy")
def latent_acceleration_backward(idx, jm, zd, lam, u, lam_d, u_d, acc_out, a_bar,  # noqa: ANN001, ANN201
                                 grad_vm, grad_jm, grad_vd, grad_g, grad_zd, grad_tau):
    """Closed-form gradients of <a_bar, zdd> with respect to vm, jm, vd, g, zd, tau (written into the grad_
    arrays), from the saved eigen-decompositions and the forward output ``acc_out``."""
    bsz = zd.shape[0]
    n_chunks = (bsz + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        _backward_range(c * _CHUNK, min(bsz, (c + 1) * _CHUNK), idx, jm, zd, lam, u, lam_d, u_d, acc_out, a_bar,
                        grad_vm, grad_jm, grad_vd, grad_g, grad_zd, grad_tau)


def set_threads(n: int) -> None:
    """Use ``n`` numba threads (at most the number numba started with) for the kernels."""
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
