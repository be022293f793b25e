"""Compiled (numba) kernels of the fused training path: the whole RK4 latent rollout of K models (decoder pullback
of the held force, the mass, damping and potential networks, the per-state latent acceleration of
:mod:`rolnn.core.kernels`) and its adjoint, in float64, for chunks of windows.

Layout: inside a chunk every quantity is feature-major, (features, C) with the C windows of the chunk innermost, so
that each layer's product and each element-wise operation is one contiguous loop over the windows (which the
compiler vectorises); the per-state eigen-kernels of :mod:`rolnn.core.kernels` run on batch-major copies. The
networks' and the decoder's intermediate values of every stage are kept in tapes for the backward.

Networks (mass: forward-mode Jacobian; damping: value; potential: reverse-mode gradient) and their backward are
those of :mod:`rolnn.core.lagrangian` (``_mlp_forward`` / ``_mlp_backward``), the decoder pullback that of
``BiorthogonalAutoencoder.decode_with_slopes`` + ``pullback``, and RK4 and its adjoint those written out in
:mod:`rolnn.core.fused`. Weights of each net are padded into (L + 1, R, R) blocks (``sizes`` gives the true widths
[d, w_1 .. w_L, out]); the decoder's Phi into (n_layers, N, N) (``dims`` gives [n_0 .. n_L]).

Called by :class:`rolnn.core.fused.FusedRollout`; tested against the stage-wise path and the reference path.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rolnn.core.kernels import _backward_range, _forward_range

_FM = {"contract", "reassoc", "nsz", "arcp"}
CHUNK = 128
"""Windows per chunk at most: the unit of the feature-major loops and of the parallel loop (one thread, pendulum,
fwd + bwd of one rollout at batch 500: 178 / 140 / 125 / 118 / 117 ms for chunks of 16 / 32 / 64 / 128 / 256;
:func:`rolnn.core.fused.chunk_size` splits a batch further so that every thread has a chunk)."""


# ----------------------------------------------------------------------------- small dense helpers
@njit(cache=True, fastmath=_FM, error_model="numpy")
def _wt(w, trans, j, i):  # noqa: ANN001, ANN202
    return w[i, j] if trans else w[j, i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _gemv_into(w, trans, n_out, n_in, x, cn, out):  # noqa: ANN001, ANN202
    """out[j, :] += sum_i A[j, i] x[i, :] for j < n_out, i < n_in, with A = w or (``trans``) w^T: blocks of 4 x 4
    weights held in registers over the loop across the windows (2-3x the speed of the plain triple loop)."""
    j = 0
    while j + 4 <= n_out:
        i = 0
        while i + 4 <= n_in:
            w00, w01, w02, w03 = _wt(w, trans, j, i), _wt(w, trans, j, i + 1), _wt(w, trans, j, i + 2), \
                _wt(w, trans, j, i + 3)
            w10, w11, w12, w13 = _wt(w, trans, j + 1, i), _wt(w, trans, j + 1, i + 1), _wt(w, trans, j + 1, i + 2), \
                _wt(w, trans, j + 1, i + 3)
            w20, w21, w22, w23 = _wt(w, trans, j + 2, i), _wt(w, trans, j + 2, i + 1), _wt(w, trans, j + 2, i + 2), \
                _wt(w, trans, j + 2, i + 3)
            w30, w31, w32, w33 = _wt(w, trans, j + 3, i), _wt(w, trans, j + 3, i + 1), _wt(w, trans, j + 3, i + 2), \
                _wt(w, trans, j + 3, i + 3)
            for c in range(cn):
                x0, x1, x2, x3 = x[i, c], x[i + 1, c], x[i + 2, c], x[i + 3, c]
                out[j, c] += w00 * x0 + w01 * x1 + w02 * x2 + w03 * x3
                out[j + 1, c] += w10 * x0 + w11 * x1 + w12 * x2 + w13 * x3
                out[j + 2, c] += w20 * x0 + w21 * x1 + w22 * x2 + w23 * x3
                out[j + 3, c] += w30 * x0 + w31 * x1 + w32 * x2 + w33 * x3
            i += 4
        while i < n_in:
            w0, w1, w2, w3 = _wt(w, trans, j, i), _wt(w, trans, j + 1, i), _wt(w, trans, j + 2, i), \
                _wt(w, trans, j + 3, i)
            for c in range(cn):
                xc = x[i, c]
                out[j, c] += w0 * xc
                out[j + 1, c] += w1 * xc
                out[j + 2, c] += w2 * xc
                out[j + 3, c] += w3 * xc
            i += 1
        j += 4
    while j < n_out:
        for i in range(n_in):
            wji = _wt(w, trans, j, i)
            for c in range(cn):
                out[j, c] += wji * x[i, c]
        j += 1


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _affine(w, b, n_out, n_in, x, cn, out):  # noqa: ANN001, ANN202
    """out[j, :] = b[j] + sum_i w[j, i] x[i, :] (j < n_out)."""
    for j in range(n_out):
        bj = b[j]
        for c in range(cn):
            out[j, c] = bj
    _gemv_into(w, False, n_out, n_in, x, cn, out)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _matvec(w, n_out, n_in, x, cn, out):  # noqa: ANN001, ANN202
    """out[j, :] = sum_i w[j, i] x[i, :] (j < n_out)."""
    for j in range(n_out):
        for c in range(cn):
            out[j, c] = 0.0
    _gemv_into(w, False, n_out, n_in, x, cn, out)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _matvec_t(w, n_out, n_in, g, cn, out):  # noqa: ANN001, ANN202
    """out[i, :] = sum_j w[j, i] g[j, :] (i < n_in): the transpose product of a layer of n_out x n_in."""
    for i in range(n_in):
        for c in range(cn):
            out[i, c] = 0.0
    _gemv_into(w, True, n_in, n_out, g, cn, out)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _outer(gw, n_out, n_in, g, x, cn):  # noqa: ANN001, ANN202
    """gw[j, i] += sum_c g[j, c] x[i, c]: blocks of 2 x 4 dot products over the windows."""
    j = 0
    while j + 2 <= n_out:
        i = 0
        while i + 4 <= n_in:
            a00 = a01 = a02 = a03 = a10 = a11 = a12 = a13 = 0.0
            for c in range(cn):
                g0, g1 = g[j, c], g[j + 1, c]
                x0, x1, x2, x3 = x[i, c], x[i + 1, c], x[i + 2, c], x[i + 3, c]
                a00 += g0 * x0
                a01 += g0 * x1
                a02 += g0 * x2
                a03 += g0 * x3
                a10 += g1 * x0
                a11 += g1 * x1
                a12 += g1 * x2
                a13 += g1 * x3
            gw[j, i] += a00
            gw[j, i + 1] += a01
            gw[j, i + 2] += a02
            gw[j, i + 3] += a03
            gw[j + 1, i] += a10
            gw[j + 1, i + 1] += a11
            gw[j + 1, i + 2] += a12
            gw[j + 1, i + 3] += a13
            i += 4
        while i < n_in:
            a0 = a1 = 0.0
            for c in range(cn):
                a0 += g[j, c] * x[i, c]
                a1 += g[j + 1, c] * x[i, c]
            gw[j, i] += a0
            gw[j + 1, i] += a1
            i += 1
        j += 2
    while j < n_out:
        for i in range(n_in):
            acc = 0.0
            for c in range(cn):
                acc += g[j, c] * x[i, c]
            gw[j, i] += acc
        j += 1


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _rowsum(gb, n, g, cn):  # noqa: ANN001, ANN202
    for j in range(n):
        acc = 0.0
        for c in range(cn):
            acc += g[j, c]
        gb[j] += acc


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split so that k * _LN2_HI is exact for |k| < 2^11 (fdlibm)
_LN2_LO = 1.90821492927058770002e-10
_EXP_C = (1.0, 1.0, 1.0 / 2, 1.0 / 6, 1.0 / 24, 1.0 / 120, 1.0 / 720, 1.0 / 5040, 1.0 / 40320, 1.0 / 362880,
          1.0 / 3628800, 1.0 / 39916800, 1.0 / 479001600, 1.0 / 6227020800)


_ROUND = 6755399441055744.0  # 1.5 * 2^52: t = x + _ROUND rounds x to an integer k held in the low bits of t
_ROUND_BITS = 4843621399236968448  # the int64 bits of _ROUND


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _exp_nonpositive(x, n, out, work):  # noqa: ANN001, ANN202
    """out[:n] = exp(x[:n]) for x <= 0, in arithmetic that vectorises (no libm call, no float -> int conversion):
    x = k ln 2 + r with |r| <= ln 2 / 2 (Cody-Waite), exp(r) by its Taylor polynomial of degree 13 (truncation
    < 1e-17 relative), 2^k from the exponent bits, k read off the low bits of x / ln 2 + 1.5 * 2^52. Below -708
    the result is 0 (exp(-708) < 4e-308). ``work``: float scratch (no reassociation here: it would undo the
    rounding trick)."""
    for c in range(n):
        xc = max(x[c], -708.0)
        t = xc * _LOG2E + _ROUND
        work[c] = t
        kf = t - _ROUND
        r = (xc - kf * _LN2_HI) - kf * _LN2_LO
        p = _EXP_C[13]
        for j in range(12, -1, -1):
            p = p * r + _EXP_C[j]
        out[c] = p if x[c] >= -708.0 else 0.0
    bits = work[:n].view(np.int64)
    for c in range(n):
        bits[c] = (bits[c] - _ROUND_BITS + 1023) << 52
    for c in range(n):
        out[c] *= work[c]


_ATANH_C = tuple(1.0 / (2 * j + 1) for j in range(11))
_LN2 = 0.6931471805599453
_SQRT2_M1 = 0.41421356237309503


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _log1p_unit(e):  # noqa: ANN001, ANN202
    """log(1 + e) for 0 <= e <= 1 in pure arithmetic (a loop over it vectorises): 2 atanh(s) with s = e / (2 + e)
    for e <= sqrt 2 - 1, else ln 2 + 2 atanh(s), s = (e - 1) / (3 + e) (i.e. log((1 + e) / 2)); |s| <= 0.172,
    and 11 terms of the atanh series (truncation < 3e-17 relative)."""
    low = e <= _SQRT2_M1
    s = (e if low else e - 1.0) / ((2.0 + e) if low else (3.0 + e))
    s2 = s * s
    p = _ATANH_C[10]
    for j in range(9, -1, -1):
        p = p * s2 + _ATANH_C[j]
    return (0.0 if low else _LN2) + 2.0 * s * p


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _softplus_sigmoid_flat(a, m, h, sg, tmp, tmp2, work):  # noqa: ANN001, ANN202
    """h[:m] = softplus(a[:m]) (torch's: a itself above 20), sg[:m] = sigmoid(a[:m]) for flat arrays, from
    e = exp(-|a|): sigmoid = 1 / (1 + e) (a >= 0) or e / (1 + e), softplus = max(a, 0) + log1p(e).
    tmp, tmp2, work: scratch of at least m."""
    for c in range(m):
        tmp[c] = -abs(a[c])
    _exp_nonpositive(tmp, m, tmp2, work)
    for c in range(m):
        x = a[c]
        e = tmp2[c]
        inv = 1.0 / (1.0 + e)
        sg[c] = inv if x >= 0.0 else e * inv
        h[c] = x if x > 20.0 else max(x, 0.0) + _log1p_unit(e)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _softplus_sigmoid(a, n, cn, h, sg, tmp, tmp2, work):  # noqa: ANN001, ANN202
    """h = softplus(a), sg = sigmoid(a) element-wise over (n, cn) of (R, C) arrays: one flat pass over the n rows
    when the chunk is full (cn = C), else row by row. tmp, tmp2, work: flat scratch of at least R C."""
    c_max = a.shape[1]
    if cn == c_max:
        _softplus_sigmoid_flat(a.reshape(-1), n * c_max, h.reshape(-1), sg.reshape(-1), tmp, tmp2, work)
        return
    for j in range(n):
        _softplus_sigmoid_flat(a[j], cn, h[j], sg[j], tmp, tmp2, work)


# ----------------------------------------------------------------------------- the three networks
@njit(cache=True, fastmath=_FM, error_model="numpy")
def _value_forward(w, b, sizes, z, cn, sg, h, a, out):  # noqa: ANN001, ANN202
    """A softplus MLP's value at z (d, C): hidden sigmoids and values into sg, h (L, R, C), output (out, C)."""
    n_hidden = sizes.shape[0] - 2
    flat = a.shape[0] * a.shape[1]
    tmp = np.empty(flat)
    tmp2 = np.empty(flat)
    work = np.empty(flat)
    for layer in range(n_hidden):
        if layer == 0:
            _affine(w[0], b[0], sizes[1], sizes[0], z, cn, a)
        else:
            _affine(w[layer], b[layer], sizes[layer + 1], sizes[layer], h[layer - 1], cn, a)
        _softplus_sigmoid(a, sizes[layer + 1], cn, h[layer], sg[layer], tmp, tmp2, work)
    _affine(w[n_hidden], b[n_hidden], sizes[n_hidden + 1], sizes[n_hidden], h[n_hidden - 1], cn, out)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _jacobian_forward(w, b, sizes, z, cn, sg, h, pre, tan, a, out, jac):  # noqa: ANN001, ANN202
    """Value and forward-mode Jacobian of a softplus MLP at z (d, C): pre-activation tangents into pre (L, d, R, C)
    (layers >= 1), the output (p, C) and its tangents jac (d, p, C). ``tan`` is scratch (2, d, R, C)."""
    n_hidden = sizes.shape[0] - 2
    d = sizes[0]
    _value_forward(w, b, sizes, z, cn, sg, h, a, out)
    for layer in range(n_hidden):
        wo, wi = sizes[layer + 1], sizes[layer]
        cur = tan[layer % 2]
        prev = tan[(layer + 1) % 2]
        for k in range(d):
            if layer == 0:
                for j in range(wo):
                    wjk = w[0, j, k]
                    for c in range(cn):
                        cur[k, j, c] = sg[0, j, c] * wjk
            else:
                _matvec(w[layer], wo, wi, prev[k], cn, pre[layer, k])
                for j in range(wo):
                    for c in range(cn):
                        cur[k, j, c] = sg[layer, j, c] * pre[layer, k, j, c]
    last = tan[(n_hidden - 1) % 2]
    for k in range(d):
        _matvec(w[n_hidden], sizes[n_hidden + 1], sizes[n_hidden], last[k], cn, jac[k])


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _gradient_forward(w, b, sizes, z, cn, sg, h, r, q, a, out, grad):  # noqa: ANN001, ANN202
    """dV/dz (d, C) of a scalar softplus MLP by the reverse chain r_L = w_out o sigma_L, r_l = q_l o sigma_l with
    q_l = W_{l+1}^T r_{l+1}; grad = W_1^T r_1. Keeps sg, h, r, q (L, R, C)."""
    n_hidden = sizes.shape[0] - 2
    _value_forward(w, b, sizes, z, cn, sg, h, a, out)
    top = n_hidden - 1
    for j in range(sizes[top + 1]):
        wj = w[n_hidden, 0, j]
        for c in range(cn):
            r[top, j, c] = wj * sg[top, j, c]
    for layer in range(top - 1, -1, -1):
        _matvec_t(w[layer + 1], sizes[layer + 2], sizes[layer + 1], r[layer + 1], cn, q[layer])
        for j in range(sizes[layer + 1]):
            for c in range(cn):
                r[layer, j, c] = q[layer, j, c] * sg[layer, j, c]
    _matvec_t(w[0], sizes[1], sizes[0], r[0], cn, grad)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _tangent(w, sizes, layer, sg, pre, k, cn, out):  # noqa: ANN001, ANN202
    """The tangent d h_layer / d z_k (R, C) from the tape: sigma o pre (layer >= 1), sigma o W_1[:, k] (layer 0)."""
    for j in range(sizes[layer + 1]):
        if layer == 0:
            wjk = w[0, j, k]
            for c in range(cn):
                out[j, c] = sg[0, j, c] * wjk
        else:
            for c in range(cn):
                out[j, c] = sg[layer, j, c] * pre[layer, k, j, c]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _value_backward(w, sizes, z, cn, sg, h, g_out, gw, gb, gx, gx2, ga):  # noqa: ANN001, ANN202
    """Cotangents of <g_out, out> (out, C): parameters added into gw, gb; the input's returned in gx (d, C)
    (gx2, ga scratch (R, C))."""
    n_hidden = sizes.shape[0] - 2
    nl = n_hidden
    _outer(gw[nl], sizes[nl + 1], sizes[nl], g_out, h[nl - 1], cn)
    _rowsum(gb[nl], sizes[nl + 1], g_out, cn)
    _matvec_t(w[nl], sizes[nl + 1], sizes[nl], g_out, cn, gx)
    for layer in range(n_hidden - 1, -1, -1):
        wo, wi = sizes[layer + 1], sizes[layer]
        for j in range(wo):
            for c in range(cn):
                ga[j, c] = gx[j, c] * sg[layer, j, c]
        if layer == 0:
            _outer(gw[0], wo, wi, ga, z, cn)
        else:
            _outer(gw[layer], wo, wi, ga, h[layer - 1], cn)
        _rowsum(gb[layer], wo, ga, cn)
        _matvec_t(w[layer], wo, wi, ga, cn, gx2)
        for i in range(wi):
            for c in range(cn):
                gx[i, c] = gx2[i, c]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _jacobian_backward(w, sizes, z, cn, sg, h, pre, g_out, g_jac, gw, gb, gx, gx2, ga, gt, gt2, gp, tn):  # noqa: ANN001, ANN202
    """Cotangents of <g_out, out> + <g_jac, J> for :func:`_jacobian_forward`: parameters into gw, gb; the input's
    into gx (d, C). Scratch: gx2, ga, tn (R, C); gt, gt2, gp (d, R, C)."""
    n_hidden = sizes.shape[0] - 2
    d = sizes[0]
    nl = n_hidden
    _outer(gw[nl], sizes[nl + 1], sizes[nl], g_out, h[nl - 1], cn)
    for k in range(d):
        _tangent(w, sizes, nl - 1, sg, pre, k, cn, tn)
        _outer(gw[nl], sizes[nl + 1], sizes[nl], g_jac[k], tn, cn)
        _matvec_t(w[nl], sizes[nl + 1], sizes[nl], g_jac[k], cn, gt[k])
    _rowsum(gb[nl], sizes[nl + 1], g_out, cn)
    _matvec_t(w[nl], sizes[nl + 1], sizes[nl], g_out, cn, gx)
    for layer in range(n_hidden - 1, -1, -1):
        wo, wi = sizes[layer + 1], sizes[layer]
        for j in range(wo):
            for c in range(cn):
                s = sg[layer, j, c]
                ga[j, c] = gx[j, c] * s
        for k in range(d):
            for j in range(wo):
                if layer == 0:
                    wjk = w[0, j, k]
                    for c in range(cn):
                        s = sg[0, j, c]
                        ga[j, c] += gt[k, j, c] * wjk * (s * (1.0 - s))
                        gp[k, j, c] = gt[k, j, c] * s
                else:
                    for c in range(cn):
                        s = sg[layer, j, c]
                        ga[j, c] += gt[k, j, c] * pre[layer, k, j, c] * (s * (1.0 - s))
                        gp[k, j, c] = gt[k, j, c] * s
        if layer == 0:
            for k in range(d):
                for j in range(wo):
                    acc = 0.0
                    for c in range(cn):
                        acc += gp[k, j, c]
                    gw[0, j, k] += acc
        else:
            for k in range(d):
                _tangent(w, sizes, layer - 1, sg, pre, k, cn, tn)
                _outer(gw[layer], wo, wi, gp[k], tn, cn)
                _matvec_t(w[layer], wo, wi, gp[k], cn, gt2[k])
            for k in range(d):
                for i in range(wi):
                    for c in range(cn):
                        gt[k, i, c] = gt2[k, i, c]
        if layer == 0:
            _outer(gw[0], wo, wi, ga, z, cn)
        else:
            _outer(gw[layer], wo, wi, ga, h[layer - 1], cn)
        _rowsum(gb[layer], wo, ga, cn)
        _matvec_t(w[layer], wo, wi, ga, cn, gx2)
        for i in range(wi):
            for c in range(cn):
                gx[i, c] = gx2[i, c]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _gradient_backward(w, sizes, z, cn, sg, h, r, q, g_g, gw, gb, gx, gx2, ga, gr, gr2, gsig):  # noqa: ANN001, ANN202
    """Cotangents of <g_g, dV/dz> for :func:`_gradient_forward`: parameters into gw, gb, the input's into gx
    (d, C). Scratch: gx2, ga, gr, gr2 (R, C), gsig (L, R, C)."""
    n_hidden = sizes.shape[0] - 2
    d = sizes[0]
    _matvec(w[0], sizes[1], d, g_g, cn, gr)
    _outer(gw[0], sizes[1], d, r[0], g_g, cn)
    for i in range(n_hidden):
        wi = sizes[i + 1]
        if i < n_hidden - 1:
            wn = sizes[i + 2]
            for m in range(wi):
                for c in range(cn):
                    gsig[i, m, c] = gr[m, c] * q[i, m, c]
                    gr[m, c] = gr[m, c] * sg[i, m, c]  # now g_q
            _outer(gw[i + 1], wn, wi, r[i + 1], gr, cn)
            _matvec(w[i + 1], wn, wi, gr, cn, gr2)
            for j in range(wn):
                for c in range(cn):
                    gr[j, c] = gr2[j, c]
        else:
            for m in range(wi):
                wm = w[n_hidden, 0, m]
                acc = 0.0
                for c in range(cn):
                    gsig[i, m, c] = gr[m, c] * wm
                    acc += gr[m, c] * sg[i, m, c]
                gw[n_hidden, 0, m] += acc
    for i in range(n_hidden - 1, -1, -1):
        wo, wi = sizes[i + 1], sizes[i]
        for m in range(wo):
            for c in range(cn):
                s = sg[i, m, c]
                v = gsig[i, m, c] * (s * (1.0 - s))
                if i < n_hidden - 1:
                    v += gx[m, c] * s
                ga[m, c] = v
        if i == 0:
            _outer(gw[0], wo, wi, ga, z, cn)
        else:
            _outer(gw[i], wo, wi, ga, h[i - 1], cn)
        _rowsum(gb[i], wo, ga, cn)
        _matvec_t(w[i], wo, wi, ga, cn, gx2)
        for j in range(wi):
            for c in range(cn):
                gx[j, c] = gx2[j, c]


# ----------------------------------------------------------------------------- decoder pullback d phi(z)^T tau
@njit(cache=True, fastmath=_FM, error_model="numpy")
def _pullback_forward(phi, pb, dims, act, z, cn, y, dy, d2y, gin, mm, u, u2):  # noqa: ANN001, ANN202
    """d phi(z)^T tau for z (d, C) and tau in gin[0] (n, C), into gin[n_layers] (d, C); keeps the activation values
    and slopes y, dy, d2y and the products mm (n_layers, N, C), and the pullback's inputs gin (n_layers + 1, N, C).
    ``act`` = (alpha, beta, a, c, shift); u, u2 scratch (N, C)."""
    alpha, beta, a2, cc, shift = act[0], act[1], act[2], act[3], act[4]
    n_layers = dims.shape[0] - 1
    dz = dims[n_layers]
    for r_ in range(dz):
        for c in range(cn):
            u[r_, c] = z[r_, c]
    for i in range(n_layers - 1, -1, -1):
        dim = dims[i + 1]
        for r_ in range(dim):
            for c in range(cn):
                x = u[r_, c]
                w_ = alpha * x - beta
                rr = math.sqrt(w_ * w_ + 2.0 * a2)
                y[i, r_, c] = (cc / a2) * x - shift + rr / a2
                dy[i, r_, c] = cc / a2 + (alpha / a2) * (w_ / rr)
                d2y[i, r_, c] = (2.0 * alpha * alpha) / (rr * rr * rr)
        if i > 0:
            _affine(phi[i], pb[i], dims[i], dim, y[i], cn, u2)
            for r_ in range(dims[i]):
                for c in range(cn):
                    u[r_, c] = u2[r_, c]
    for i in range(n_layers):
        _matvec_t(phi[i], dims[i], dims[i + 1], gin[i], cn, mm[i])
        for r_ in range(dims[i + 1]):
            for c in range(cn):
                gin[i + 1, r_, c] = mm[i, r_, c] * dy[i, r_, c]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _pullback_backward(phi, dims, g_bar, cn, y, dy, d2y, gin, mm, gphi, gpb, dyb, gb1, gb2, gz):  # noqa: ANN001, ANN202
    """Cotangents of <g_bar, d phi(z)^T tau> (g_bar (d, C)): Phi's and the biases' into gphi, gpb; z's into gz
    (d, C). Scratch: dyb (n_layers, N, C), gb1, gb2 (N, C)."""
    n_layers = dims.shape[0] - 1
    for r_ in range(dims[n_layers]):
        for c in range(cn):
            gb1[r_, c] = g_bar[r_, c]
    for i in range(n_layers - 1, -1, -1):
        dim = dims[i + 1]
        for r_ in range(dim):  # gb1 becomes m_bar
            for c in range(cn):
                g = gb1[r_, c]
                dyb[i, r_, c] = g * mm[i, r_, c]
                gb1[r_, c] = g * dy[i, r_, c]
        _outer(gphi[i], dims[i], dim, gin[i], gb1, cn)
        if i > 0:
            _matvec(phi[i], dims[i], dim, gb1, cn, gb2)
            for r_ in range(dims[i]):
                for c in range(cn):
                    gb1[r_, c] = gb2[r_, c]
    # the chain of the slopes: u_{i-1} = Phi_i y_i + b_i, dy_i = s'(u_i)
    for i in range(n_layers):
        dim = dims[i + 1]
        if i > 0:  # gb1 holds the cotangent of layer i's output (dims[i])
            _outer(gphi[i], dims[i], dim, gb1, y[i], cn)
            _rowsum(gpb[i], dims[i], gb1, cn)
            _matvec_t(phi[i], dims[i], dim, gb1, cn, gb2)
            for r_ in range(dim):
                for c in range(cn):
                    gb2[r_, c] = dyb[i, r_, c] * d2y[i, r_, c] + gb2[r_, c] * dy[i, r_, c]
        else:
            for r_ in range(dim):
                for c in range(cn):
                    gb2[r_, c] = dyb[i, r_, c] * d2y[i, r_, c]
        for r_ in range(dim):
            for c in range(cn):
                gb1[r_, c] = gb2[r_, c]
    for r_ in range(dims[n_layers]):
        for c in range(cn):
            gz[r_, c] = gb1[r_, c]


# ----------------------------------------------------------------------------- RK4 over a chunk of windows
@njit(cache=True, fastmath=_FM, error_model="numpy")
def _chunk_forward(k, kc, b0, cn, wm, bm, sm, wd, bd, sd, wv, bv, sv, idx, phi, pb, dims, act, z0, v0, tau,  # noqa: ANN001, ANN202, PLR0913
                   latent, h, zs_out, vs_out, tp):
    zs_t, vs_t, fl_t, sgm, hm, prem, sgd, hd, sgv, hv, rv, qv, jm_t, lam_t, u_t, lamd_t, ud_t, acc_t, \
        dy_t, d2y_t, y_t, gin_t, mm_t = tp
    d = sm[0]
    p = sm[sm.shape[0] - 1]
    big_r = wm.shape[3]
    big_n = phi.shape[3]
    n = dims[0]
    nl = dims.shape[0] - 1
    c_max = zs_t.shape[3]
    steps = tau.shape[2]
    a = np.empty((big_r, c_max))
    tanb = np.empty((2, d, big_r, c_max))
    outm = np.empty((big_r, c_max))
    jac = np.empty((d, big_r, c_max))
    outd = np.empty((big_r, c_max))
    outv = np.empty((big_r, c_max))
    grad = np.empty((big_r, c_max))
    vm_bm = np.empty((c_max, p))
    vd_bm = np.empty((c_max, p))
    g_bm = np.empty((c_max, d))
    zd_bm = np.empty((c_max, d))
    tau_bm = np.empty((c_max, d))
    uu = np.empty((big_n, c_max))
    uu2 = np.empty((big_n, c_max))
    z = np.empty((d, c_max))
    v = np.empty((d, c_max))
    vel = np.empty((4, d, c_max))
    acc = np.empty((4, d, c_max))
    for c in range(cn):
        for i in range(d):
            z[i, c] = z0[k, b0 + c, i]
            v[i, c] = v0[k, b0 + c, i]
            zs_out[k, b0 + c, 0, i] = z[i, c]
            vs_out[k, b0 + c, 0, i] = v[i, c]
    half = 0.5 * h
    for step in range(steps):
        if latent:
            g0 = gin_t[kc, step, 0]
            for r_ in range(n):
                for c in range(cn):
                    g0[r_, c] = tau[k, b0 + c, step, r_]
            _pullback_forward(phi[k], pb[k], dims, act, z, cn, y_t[kc, step], dy_t[kc, step], d2y_t[kc, step],
                              gin_t[kc, step], mm_t[kc, step], uu, uu2)
        for st in range(4):
            s = 4 * step + st
            zst = zs_t[kc, s]
            vst = vs_t[kc, s]
            for i in range(d):
                for c in range(cn):
                    if st == 0:
                        zst[i, c] = z[i, c]
                        vst[i, c] = v[i, c]
                    elif st == 1:
                        zst[i, c] = z[i, c] + half * v[i, c]
                        vst[i, c] = v[i, c] + half * acc[0, i, c]
                    elif st == 2:
                        zst[i, c] = z[i, c] + half * vel[1, i, c]
                        vst[i, c] = v[i, c] + half * acc[1, i, c]
                    else:
                        zst[i, c] = z[i, c] + h * vel[2, i, c]
                        vst[i, c] = v[i, c] + h * acc[2, i, c]
                    vel[st, i, c] = vst[i, c]
            fl = fl_t[kc, s]
            if latent:
                src = gin_t[kc, step, nl]
            else:
                g0 = gin_t[kc, s, 0]
                for r_ in range(n):
                    for c in range(cn):
                        g0[r_, c] = tau[k, b0 + c, step, r_]
                _pullback_forward(phi[k], pb[k], dims, act, zst, cn, y_t[kc, s], dy_t[kc, s], d2y_t[kc, s],
                                  gin_t[kc, s], mm_t[kc, s], uu, uu2)
                src = gin_t[kc, s, nl]
            for i in range(d):
                for c in range(cn):
                    fl[i, c] = src[i, c]
            _jacobian_forward(wm[k], bm[k], sm, zst, cn, sgm[kc, s], hm[kc, s], prem[kc, s], tanb, a, outm, jac)
            _value_forward(wd[k], bd[k], sd, zst, cn, sgd[kc, s], hd[kc, s], a, outd)
            _gradient_forward(wv[k], bv[k], sv, zst, cn, sgv[kc, s], hv[kc, s], rv[kc, s], qv[kc, s], a, outv, grad)
            jm = jm_t[kc, s]
            for c in range(cn):
                for t in range(p):
                    vm_bm[c, t] = outm[t, c]
                    vd_bm[c, t] = outd[t, c]
                for i in range(d):
                    g_bm[c, i] = grad[i, c]
                    zd_bm[c, i] = vst[i, c]
                    tau_bm[c, i] = fl[i, c]
            for kk in range(d):
                for t in range(p):
                    for c in range(cn):
                        jm[kk, c, t] = jac[kk, t, c]
            warm = s > 0
            sp = s - 1 if warm else s
            _forward_range(0, cn, idx, vm_bm, jm, vd_bm, g_bm, zd_bm, tau_bm, True, lam_t[kc, s], u_t[kc, s],
                           lamd_t[kc, s], ud_t[kc, s], acc_t[kc, s], u_t[kc, sp], ud_t[kc, sp], warm)
            for c in range(cn):
                for i in range(d):
                    acc[st, i, c] = acc_t[kc, s, c, i]
        for i in range(d):
            for c in range(cn):
                z[i, c] = z[i, c] + h / 6 * (v[i, c] + 2 * vel[1, i, c] + 2 * vel[2, i, c] + vel[3, i, c])
                v[i, c] = v[i, c] + h / 6 * (acc[0, i, c] + 2 * acc[1, i, c] + 2 * acc[2, i, c] + acc[3, i, c])
        for c in range(cn):
            for i in range(d):
                zs_out[k, b0 + c, step + 1, i] = z[i, c]
                vs_out[k, b0 + c, step + 1, i] = v[i, c]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _chunk_backward(k, kc, b0, cn, wm, sm, wd, sd, wv, sv, idx, phi, dims, g_zs, g_vs, latent, h, g_z0, g_v0,  # noqa: ANN001, ANN202, PLR0913
                    gwm, gbm, gwd, gbd, gwv, gbv, gphi, gpb, tp):
    zs_t, vs_t, fl_t, sgm, hm, prem, sgd, hd, sgv, hv, rv, qv, jm_t, lam_t, u_t, lamd_t, ud_t, acc_t, \
        dy_t, d2y_t, y_t, gin_t, mm_t = tp
    d = sm[0]
    p = sm[sm.shape[0] - 1]
    n_hidden = sm.shape[0] - 2
    big_r = wm.shape[3]
    big_n = phi.shape[3]
    nl = dims.shape[0] - 1
    c_max = zs_t.shape[3]
    steps = g_zs.shape[2] - 1
    bz = np.empty((d, c_max))
    bv = np.empty((d, c_max))
    gz = np.empty((d, c_max))
    gv = np.empty((d, c_max))
    gvel = np.empty((4, d, c_max))
    gacc = np.empty((4, d, c_max))
    gf = np.empty((d, c_max))
    gzsum = np.empty((d, c_max))
    gt_fm = np.empty((d, c_max))
    abar = np.empty((c_max, d))
    zd_bm = np.empty((c_max, d))
    k_vm = np.empty((c_max, p))
    k_jm = np.empty((d, c_max, p))
    k_vd = np.empty((c_max, p))
    k_g = np.empty((c_max, d))
    k_zd = np.empty((c_max, d))
    k_tau = np.empty((c_max, d))
    f_vm = np.empty((big_r, c_max))
    f_jm = np.empty((d, big_r, c_max))
    f_vd = np.empty((big_r, c_max))
    f_g = np.empty((big_r, c_max))
    gx = np.empty((big_r, c_max))
    gx2 = np.empty((big_r, c_max))
    ga = np.empty((big_r, c_max))
    tn = np.empty((big_r, c_max))
    gt = np.empty((d, big_r, c_max))
    gt2 = np.empty((d, big_r, c_max))
    gp = np.empty((d, big_r, c_max))
    gr = np.empty((big_r, c_max))
    gr2 = np.empty((big_r, c_max))
    gsig = np.empty((max(n_hidden, 1), big_r, c_max))
    dyb = np.empty((nl, big_n, c_max))
    gb1 = np.empty((big_n, c_max))
    gb2 = np.empty((big_n, c_max))
    gzp = np.empty((big_n, c_max))
    for c in range(cn):
        for i in range(d):
            bz[i, c] = g_zs[k, b0 + c, steps, i]
            bv[i, c] = g_vs[k, b0 + c, steps, i]
    c6 = h / 6
    coef = (1.0, 2.0, 2.0, 1.0)
    for step in range(steps - 1, -1, -1):
        for i in range(d):
            for c in range(cn):
                gz[i, c] = bz[i, c]
                gv[i, c] = bv[i, c]
                gf[i, c] = 0.0
                for st in range(4):
                    gvel[st, i, c] = coef[st] * c6 * bz[i, c]
                    gacc[st, i, c] = coef[st] * c6 * bv[i, c]
        for st in range(3, -1, -1):
            s = 4 * step + st
            zst = zs_t[kc, s]
            vst = vs_t[kc, s]
            for c in range(cn):
                for i in range(d):
                    abar[c, i] = gacc[st, i, c]
                    zd_bm[c, i] = vst[i, c]
            _backward_range(0, cn, idx, jm_t[kc, s], zd_bm, lam_t[kc, s], u_t[kc, s], lamd_t[kc, s], ud_t[kc, s],
                            acc_t[kc, s], abar, k_vm, k_jm, k_vd, k_g, k_zd, k_tau)
            for c in range(cn):
                for t in range(p):
                    f_vm[t, c] = k_vm[c, t]
                    f_vd[t, c] = k_vd[c, t]
                for i in range(d):
                    f_g[i, c] = k_g[c, i]
                    gt_fm[i, c] = k_tau[c, i]
            for kk in range(d):
                for t in range(p):
                    for c in range(cn):
                        f_jm[kk, t, c] = k_jm[kk, c, t]
            _jacobian_backward(wm[k], sm, zst, cn, sgm[kc, s], hm[kc, s], prem[kc, s], f_vm, f_jm, gwm[kc], gbm[kc],
                               gx, gx2, ga, gt, gt2, gp, tn)
            for i in range(d):
                for c in range(cn):
                    gzsum[i, c] = gx[i, c]
            _value_backward(wd[k], sd, zst, cn, sgd[kc, s], hd[kc, s], f_vd, gwd[kc], gbd[kc], gx, gx2, ga)
            for i in range(d):
                for c in range(cn):
                    gzsum[i, c] += gx[i, c]
            _gradient_backward(wv[k], sv, zst, cn, sgv[kc, s], hv[kc, s], rv[kc, s], qv[kc, s], f_g, gwv[kc],
                               gbv[kc], gx, gx2, ga, gr, gr2, gsig)
            for i in range(d):
                for c in range(cn):
                    gzsum[i, c] += gx[i, c]
            if latent:
                for i in range(d):
                    for c in range(cn):
                        gf[i, c] += gt_fm[i, c]
            else:
                _pullback_backward(phi[k], dims, gt_fm, cn, y_t[kc, s], dy_t[kc, s], d2y_t[kc, s], gin_t[kc, s],
                                   mm_t[kc, s], gphi[kc], gpb[kc], dyb, gb1, gb2, gzp)
                for i in range(d):
                    for c in range(cn):
                        gzsum[i, c] += gzp[i, c]
            fac = h if st == 3 else 0.5 * h
            for i in range(d):
                for c in range(cn):
                    totv = gvel[st, i, c] + k_zd[c, i]
                    gv[i, c] += totv
                    gz[i, c] += gzsum[i, c]
                    if st > 0:
                        gacc[st - 1, i, c] += fac * totv
                        gvel[st - 1, i, c] += fac * gzsum[i, c]
        if latent:
            _pullback_backward(phi[k], dims, gf, cn, y_t[kc, step], dy_t[kc, step], d2y_t[kc, step],
                               gin_t[kc, step], mm_t[kc, step], gphi[kc], gpb[kc], dyb, gb1, gb2, gzp)
            for i in range(d):
                for c in range(cn):
                    gz[i, c] += gzp[i, c]
        for i in range(d):
            for c in range(cn):
                bz[i, c] = gz[i, c] + g_zs[k, b0 + c, step, i]
                bv[i, c] = gv[i, c] + g_vs[k, b0 + c, step, i]
    for c in range(cn):
        for i in range(d):
            g_z0[k, b0 + c, i] = bz[i, c]
            g_v0[k, b0 + c, i] = bv[i, c]


@njit(cache=True, parallel=True, error_model="numpy")
def rollout_forward(wm, bm, sm, wd, bd, sd, wv, bv, sv, idx, phi, pb, dims, act, z0, v0, tau, latent, h,  # noqa: ANN001, ANN201, PLR0913
                    zs_out, vs_out, tp):
    """The RK4 rollout of K models from (z0, v0) (K, B, d) under tau (K, B, H, n): states into zs_out, vs_out
    (K, B, H + 1, d), the tapes ``tp`` (``rolnn.core.fused._take_tapes``) filled for the backward. Chunks of
    windows (of each model) run in parallel on numba's threads (set by the caller)."""
    n_models, bsz = z0.shape[0], z0.shape[1]
    c_max = tp[0].shape[3]
    n_chunks = (bsz + c_max - 1) // c_max
    for job in prange(n_models * n_chunks):
        k = job // n_chunks
        b0 = (job % n_chunks) * c_max
        _chunk_forward(k, job, b0, min(c_max, bsz - b0), wm, bm, sm, wd, bd, sd, wv, bv, sv, idx, phi, pb, dims, act,
                       z0, v0, tau, latent, h, zs_out, vs_out, tp)


@njit(cache=True, parallel=True, error_model="numpy")
def rollout_backward(wm, sm, wd, sd, wv, sv, idx, phi, dims, g_zs, g_vs, latent, h, g_z0, g_v0,  # noqa: ANN001, ANN201, PLR0913
                     gwm, gbm, gwd, gbd, gwv, gbv, gphi, gpb, tp):
    """The adjoint of :func:`rollout_forward`: from the cotangents of the states g_zs, g_vs (K, B, H + 1, d), those
    of the initial state into g_z0, g_v0 (K, B, d) and of the parameters into the per-chunk accumulators g*
    (K x chunks, ...; zeroed by the caller, summed over chunks by the caller)."""
    n_models, bsz = g_z0.shape[0], g_z0.shape[1]
    c_max = tp[0].shape[3]
    n_chunks = (bsz + c_max - 1) // c_max
    for job in prange(n_models * n_chunks):
        k = job // n_chunks
        b0 = (job % n_chunks) * c_max
        _chunk_backward(k, job, b0, min(c_max, bsz - b0), wm, sm, wd, sd, wv, sv, idx, phi, dims, g_zs, g_vs,
                        latent, h, g_z0, g_v0, gwm, gbm, gwd, gbd, gwv, gbv, gphi, gpb, tp)


def _drop_stale_cache() -> None:
    """Numba's on-disk cache of a function is keyed by its own file only, but these kernels compile in the per-state
    kernels of :mod:`rolnn.core.kernels`: when either file changes, the cached rollout kernels are deleted (a
    stamp of both files' sha256 beside the cache), so that they are compiled afresh instead of running stale code."""
    import hashlib
    from pathlib import Path

    from rolnn.core import kernels

    try:
        cache_dir = Path(rollout_forward._cache._cache_path)
    except AttributeError:  # another numba: nothing to check
        return
    digest = hashlib.sha256(Path(kernels.__file__).read_bytes() + Path(__file__).read_bytes()).hexdigest()
    stamp = cache_dir / "rollout_kernels.sources.sha256"
    try:
        if stamp.is_file() and stamp.read_text() == digest:
            return
        for f in cache_dir.glob("rollout_kernels.*.nb[ic]"):
            f.unlink(missing_ok=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: numba then caches elsewhere or not at all
        return


_drop_stale_cache()
