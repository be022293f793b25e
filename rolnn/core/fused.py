"""The fused training path: eq. loss_RO_LNN of K models of one architecture in one pass, the whole RK4 latent
rollout (decoder pullback of the force, the three networks of the latent LNN, the per-state latent acceleration)
as one autograd node whose forward and adjoint are compiled kernels (:mod:`rolnn.core.rollout_kernels`).

Why: the stage-wise fast path (:class:`rolnn.core.lagrangian.LatentAccelerationNode`, one node per RK4 stage)
records ~40 stages x (a node, the decoder's autograd graph, the RK4 arithmetic) per window batch, ~300 torch
operations of a few microseconds each per stage; at batch 32 and 128 that fixed cost, not the arithmetic, set
the time of a step. Here one call runs the rollout and one its adjoint (RK4 written out below), and every array
carries a leading model dimension K, so that K models (seeds, learning rates) share one pass: each model's slice is
the computation it would have alone, so its loss and gradients are its own to round-off (``tests/test_fastpath.py``).
The AE's reconstruction term and the lift of the predicted velocities stay torch operations (a dozen per step).

Shapes: K models, B windows, H steps, n observed and d latent coordinates. Stacked parameters come from
:func:`stack_parameters` (``torch.stack`` of the models' own parameters: the gradients flow back to them).

RK4 and its adjoint (one step of length h from (z, v); f the latent acceleration)::

    v1 = v,            a1 = f(z, v1)
    v2 = v + h/2 a1,   a2 = f(z + h/2 v1, v2)
    v3 = v + h/2 a2,   a3 = f(z + h/2 v2, v3)
    v4 = v + h a3,     a4 = f(z + h v3, v4)
    z' = z + h/6 (v1 + 2 v2 + 2 v3 + v4),  v' = v + h/6 (a1 + 2 a2 + 2 a3 + a4).

Given the cotangents (Z, V) of (z', v'): the stage velocities get h/6 (1, 2, 2, 1) Z and the stage accelerations
h/6 (1, 2, 2, 1) V; stages are visited 4 -> 1, each stage's VJP giving the cotangents of its position and velocity
inputs, which pass to z, v and (through the h/2, h/2, h factors) to the previous stage's velocity and acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rolnn.core.autoencoder import lift_jet, reduce_jet
from rolnn.core.geometry import sym_index
from rolnn.core.lagrangian import use_torch_threads


# ----------------------------------------------------------------------------- parameters of K models
@dataclass(frozen=True)
class Layout:
    """What the fused node needs to know of the architecture: latent dimension, layers per LNN net, AE layer
    pairs, the activation constants, how the force is held and the step."""

    d: int
    n_mlp: int
    n_ae: int
    alpha: float
    beta: float
    a: float
    c: float
    shift: float
    hold: str
    dt: float


def fused_supported(model: object) -> bool:
    """Whether :func:`fused_losses` covers the model: no learned actuation (the puppet's B_theta(q) is a 351 x 64
    network inside the recursion, which the stage-wise path evaluates by large matrix products), on the CPU."""
    return getattr(model, "actuation", None) is None and next(model.parameters()).device.type == "cpu"


def _lnn_params(model: object) -> list[torch.Tensor]:
    nets = (model.lnn.mass_net, model.lnn.damping_net, model.lnn.potential_net)
    return [p for net in nets for lin in net.layers for p in (lin.weight, lin.bias)]


def stack_parameters(models: list) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor],
                                            list[torch.Tensor]]:
    """(LNN weights and biases, AE Phi, AE Psi, AE biases) of K models stacked along a new first dimension:
    LNN (K, out, in) / (K, out); Phi, Psi (K, n_i, n_{i+1}); biases (K, n_i). Differentiable (``torch.stack``)."""
    first = models[0]
    for m in models[1:]:
        if m.config.dims != first.config.dims or m.config.hidden != first.config.hidden \
                or m.config.activation_t != first.config.activation_t:
            raise ValueError("an ensemble needs models of one architecture (dims, hidden, activation_t); got "
                             f"{first.config.dims}/{first.config.hidden} and {m.config.dims}/{m.config.hidden}")
    if len(models) == 1:  # no copy for a single model
        lnn = [p[None] for p in _lnn_params(first)]
        phi = [w[0][None] for w in first.ae.weights]
        psi = [w[1][None] for w in first.ae.weights]
        bias = [b[None] for b in first.ae.biases]
        return lnn, phi, psi, bias
    lnn = [torch.stack(ps) for ps in zip(*(_lnn_params(m) for m in models), strict=True)]
    phi = [torch.stack([m.ae.weights[i][0] for m in models]) for i in range(len(first.ae.weights))]
    psi = [torch.stack([m.ae.weights[i][1] for m in models]) for i in range(len(first.ae.weights))]
    bias = [torch.stack([m.ae.biases[i] for m in models]) for i in range(len(first.ae.biases))]
    return lnn, phi, psi, bias


class FusedRollout(torch.autograd.Function):
    """The RK4 latent rollout of K models under held forces, as one autograd node (the forward of
    :meth:`rolnn.core.model.ROLNN.rollout`, its adjoint written out; see the module docstring), computed by the
    compiled kernels of :mod:`rolnn.core.rollout_kernels` in float64.

    Inputs: a :class:`Layout`, z0, zd0 (K, B, d), tau (K, B, H, n) (data: no gradient), then the stacked LNN
    parameters, Phi of each AE layer and the AE biases (:func:`stack_parameters`). Returns z, zd (K, B, H + 1, d),
    the initial state first. First-order gradients only."""

    @staticmethod
    def forward(ctx, lay, z0, zd0, tau, *params):  # noqa: ANN001, ANN205
        from rolnn.core import rollout_kernels

        n_lnn = 6 * lay.n_mlp
        lnn, phi, bias = params[:n_lnn], params[n_lnn:n_lnn + lay.n_ae], params[n_lnn + lay.n_ae:]
        k = 2 * lay.n_mlp
        groups = [lnn[i * k:(i + 1) * k] for i in range(3)]
        big_r = max(max(w.shape[-2:]) for ps in groups for w in ps[0::2])
        nets = [_pack_net(ps, big_r) for ps in groups]
        ae = _pack_decoder(phi, bias)
        kk, bsz, d = z0.shape
        steps = tau.shape[2]
        key, tapes = _take_tapes(kk, bsz, steps, lay, big_r, ae[0].shape[-1])
        zs = np.empty((kk, bsz, steps + 1, d))
        vs = np.empty((kk, bsz, steps + 1, d))
        act = np.array([lay.alpha, lay.beta, lay.a, lay.c, lay.shift])
        use_torch_threads()
        rollout_kernels.rollout_forward(*nets[0], *nets[1], *nets[2], sym_index(d).numpy(), *ae, act,
                                        _f64(z0), _f64(zd0), _f64(tau), lay.hold == "latent", float(lay.dt), zs, vs,
                                        tapes)
        ctx.saved = (nets, ae, key, tapes, lay, [p.shape for p in params], z0.dtype)
        return torch.from_numpy(zs).to(z0.dtype), torch.from_numpy(vs).to(z0.dtype)

    @staticmethod
    def backward(ctx, g_zs, g_vs):  # noqa: ANN001, ANN205
        from rolnn.core import rollout_kernels

        if ctx.saved is None:
            raise RuntimeError("the fused rollout supports one backward per forward (no retain_graph=True); "
                               "use ROLNN.loss(..., fused=False) for repeated backward passes")
        nets, ae, key, tapes, lay, shapes, dtype = ctx.saved
        kk, bsz, h1, d = g_zs.shape
        kc = tapes[0].shape[0]
        grads_nets = [(np.zeros((kc, *w.shape[1:])), np.zeros((kc, *b.shape[1:]))) for w, b, _ in nets]
        g_phi, g_pb = np.zeros((kc, *ae[0].shape[1:])), np.zeros((kc, *ae[1].shape[1:]))
        g_z0, g_v0 = np.empty((kk, bsz, d)), np.empty((kk, bsz, d))
        use_torch_threads()
        rollout_kernels.rollout_backward(nets[0][0], nets[0][2], nets[1][0], nets[1][2], nets[2][0], nets[2][2],
                                         sym_index(d).numpy(), ae[0], ae[2], _f64(g_zs), _f64(g_vs),
                                         lay.hold == "latent", float(lay.dt), g_z0, g_v0, *grads_nets[0],
                                         *grads_nets[1], *grads_nets[2], g_phi, g_pb, tapes)
        _return_tapes(key, tapes)
        ctx.saved = None
        out = []
        for (gw, gb), (_, _, sizes) in zip(grads_nets, nets, strict=True):
            gw = gw.reshape(kk, -1, *gw.shape[1:]).sum(1)
            gb = gb.reshape(kk, -1, *gb.shape[1:]).sum(1)
            for layer in range(len(sizes) - 1):
                o, i = sizes[layer + 1], sizes[layer]
                out += [gw[:, layer, :o, :i], gb[:, layer, :o]]
        g_phi = g_phi.reshape(kk, -1, *g_phi.shape[1:]).sum(1)
        g_pb = g_pb.reshape(kk, -1, *g_pb.shape[1:]).sum(1)
        dims = ae[2]
        out += [g_phi[:, i, :dims[i], :dims[i + 1]] for i in range(len(dims) - 1)]
        out += [g_pb[:, i, :dims[i]] for i in range(len(dims) - 1)]
        grads = [torch.from_numpy(np.ascontiguousarray(g)).to(dtype) for g in out]
        for g, shape in zip(grads, shapes, strict=True):
            if g.shape != shape:
                raise RuntimeError(f"fused rollout: gradient of shape {tuple(g.shape)} for a parameter {tuple(shape)}")
        return (None, torch.from_numpy(g_z0).to(dtype), torch.from_numpy(g_v0).to(dtype), None, *grads)


def _f64(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().numpy(), dtype=np.float64)


def _pad_layers(mats: tuple, vecs: tuple, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Matrices (K, r_i, c_i) and vectors (K, r_i) of a stack of layers -> zero-padded float64 blocks
    (K, L, size, size) and (K, L, size)."""
    kk = mats[0].shape[0]
    m_out = np.zeros((kk, len(mats), size, size))
    v_out = np.zeros((kk, len(mats), size))
    for i, (m, v) in enumerate(zip(mats, vecs, strict=True)):
        m_out[:, i, :m.shape[-2], :m.shape[-1]] = m.detach().numpy()
        v_out[:, i, :v.shape[-1]] = v.detach().numpy()
    return m_out, v_out


def _pack_net(params: tuple, big_r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights (K, out, in) and biases (K, out) of one MLP -> padded (K, L + 1, R, R), (K, L + 1, R) float64 and
    the widths [in, hidden..., out]."""
    ws, bs = params[0::2], params[1::2]
    sizes = [int(ws[0].shape[-1])] + [int(w.shape[-2]) for w in ws]
    return (*_pad_layers(ws, bs, big_r), np.array(sizes, dtype=np.int64))


def _pack_decoder(phi: tuple, bias: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phi_i (K, n_i, n_{i+1}) and biases (K, n_i) -> padded (K, L, N, N), (K, L, N) and dims [n_0 .. n_L]."""
    dims = [int(p.shape[-2]) for p in phi] + [int(phi[-1].shape[-1])]
    return (*_pad_layers(phi, bias, max(dims)), np.array(dims, dtype=np.int64))


def chunk_size(kk: int, bsz: int, threads: int) -> int:
    """Windows per chunk of the rollout kernels: at most ``rollout_kernels.CHUNK``, fewer where K models x chunks
    would leave some of ``threads`` idle."""
    from rolnn.core.rollout_kernels import CHUNK

    c_max = min(CHUNK, bsz)
    if kk * -(-bsz // c_max) < threads:
        c_max = max(1, -(-bsz // -(-threads // kk)))
    return c_max


_TAPE_POOL: dict[tuple, list] = {}


def _take_tapes(kk: int, bsz: int, steps: int, lay: Layout, big_r: int, big_n: int) -> tuple[tuple, tuple]:
    """The tapes of one fused rollout (reused from an earlier rollout of the same shapes whose backward is done):
    the stage inputs, the networks' values, sigmoids, tangents and reverse chains, the eigen-decompositions, the
    accelerations and the decoder's jets, per chunk of windows and stage; with the key of their shapes, under which
    :func:`_return_tapes` gives them back."""
    c_max = chunk_size(kk, bsz, torch.get_num_threads())
    kc = kk * (-(-bsz // c_max))
    d, n_h, n_ae = lay.d, lay.n_mlp - 1, lay.n_ae
    s = 4 * steps
    sd = steps if lay.hold == "latent" else s
    key = (kc, c_max, s, sd, d, max(n_h, 1), n_ae, big_r, big_n)
    pool = _TAPE_POOL.get(key)
    if pool:
        return key, pool.pop()
    e = np.empty
    hid = (kc, s, max(n_h, 1), big_r, c_max)
    return key, (e((kc, s, d, c_max)), e((kc, s, d, c_max)), e((kc, s, d, c_max)),  # stage z, zd, latent force
            e(hid), e(hid), e((kc, s, max(n_h, 1), d, big_r, c_max)),  # mass: sigmoid, value, tangents
            e(hid), e(hid),  # damping
            e(hid), e(hid), e(hid), e(hid),  # potential: sigmoid, value, r, q
            e((kc, s, d, c_max, d * (d + 1) // 2)), e((kc, s, c_max, d)), e((kc, s, c_max, d, d)),
            e((kc, s, c_max, d)), e((kc, s, c_max, d, d)), e((kc, s, c_max, d)),  # jm, eigen (M, D), acceleration
            e((kc, sd, n_ae, big_n, c_max)), e((kc, sd, n_ae, big_n, c_max)), e((kc, sd, n_ae, big_n, c_max)),
            e((kc, sd, n_ae + 1, big_n, c_max)), e((kc, sd, n_ae, big_n, c_max)))  # decoder: dy, d2y, y, gin, mm


def _return_tapes(key: tuple, tapes: tuple) -> None:
    pool = _TAPE_POOL.setdefault(key, [])
    if len(pool) < 2:
        pool.append(tapes)


# ----------------------------------------------------------------------------- a rollout without gradients
ROLLOUT_PIECE = 250
"""Steps per call of the compiled rollout in :func:`fused_rollout`: the tapes of one call hold ~14 KB per stage and
window (pendulum), so a 1000-step rollout of 20 windows in one call would take ~1 GB; pieces of 250 steps, each
continuing from the last state of the one before, give the same numbers in ~70 MB."""


def fused_rollout(model: object, z0: torch.Tensor, zd0: torch.Tensor, tau: torch.Tensor, dt: float,
                  hold: str = "force") -> tuple[torch.Tensor, torch.Tensor]:
    """The RK4 latent rollout of :meth:`rolnn.core.model.ROLNN.rollout` (z0, zd0 (B, d), tau (B, H, n)) by the
    compiled kernels, without gradients (evaluation: open-loop prediction checks): the same numbers to round-off,
    ~10x faster at batch 20 than the stage-wise path (measured on the pendulum, one thread). Returns z, zd
    (B, H + 1, d), the initial state first."""
    if not fused_supported(model):
        raise ValueError("fused_rollout covers models without learned actuation on the CPU; use ROLNN.rollout")
    first = model
    act = first.ae.act
    d = first.d
    lay = Layout(d=d, n_mlp=len(first.lnn.mass_net.layers), n_ae=len(first.ae.weights), alpha=act.alpha,
                 beta=act.beta, a=act.a, c=act.c, shift=act.shift, hold=hold, dt=dt)
    zs, zds = [z0[:, None]], [zd0[:, None]]
    z, zd = z0, zd0
    with torch.no_grad():
        lnn, phi, _, bias = stack_parameters([model])
        for k in range(0, tau.shape[1], ROLLOUT_PIECE):
            piece = tau[None, :, k:k + ROLLOUT_PIECE]
            zp, zdp = FusedRollout.apply(lay, z[None], zd[None], piece, *lnn, *phi, *bias)
            zs.append(zp[0, :, 1:])
            zds.append(zdp[0, :, 1:])
            z, zd = zp[0, :, -1], zdp[0, :, -1]
    return torch.cat(zs, dim=1), torch.cat(zds, dim=1)


# ----------------------------------------------------------------------------- the loss of K models
def fused_losses(models: list, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, dt: float,
                 weight_decay: float | list[float] = 0.0, hold: str = "force") -> list:
    """Eq. loss_RO_LNN of K models of one architecture in one pass: their windows q, qd (K, B, H + 1, n), tau
    (K, B, H, n) (each model its own batch, of one size; or (B, ...) shared by all), ``weight_decay`` one w or one
    per model. Returns one :class:`rolnn.core.model.LossTerms` per model, whose gradients reach that model's
    parameters only; the numbers of ``ROLNN.loss`` (to round-off)."""
    from rolnn.core.model import LossTerms

    kk = len(models)
    first = models[0]
    if not all(fused_supported(m) for m in models):
        raise ValueError("fused_losses covers models without learned actuation on the CPU; use ROLNN.loss")
    n, d = first.n, first.d
    if q.ndim == 3:
        q, qd, tau = (x[None].expand(kk, *x.shape) for x in (q, qd, tau))
    if q.ndim != 4 or q.shape[0] != kk or q.shape[-1] != n or qd.shape != q.shape \
            or tau.shape != (kk, q.shape[1], q.shape[2] - 1, n):
        raise ValueError(f"expected q, qd ({kk}, B, H+1, {n}) and tau ({kk}, B, H, {n}) (or without the model "
                         f"dimension); got {tuple(q.shape)}, {tuple(qd.shape)}, {tuple(tau.shape)}")
    if hold not in ("force", "latent"):
        raise ValueError(f"hold must be 'force' or 'latent', got {hold!r}")
    wds = list(weight_decay) if isinstance(weight_decay, (list, tuple)) else [weight_decay] * kk
    if len(wds) != kk:
        raise ValueError(f"weight_decay: one value or one per model ({kk}), got {len(wds)}")
    _, b, h1, _ = q.shape
    lnn, phi, psi, bias = stack_parameters(models)
    act = first.ae.act
    qf, qdf = q.reshape(kk, b * h1, n), qd.reshape(kk, b * h1, n)
    z, zd = reduce_jet(qf, qdf, psi, bias, act)
    q_rec, qd_rec = lift_jet(z, zd, phi, bias, act)
    l_ae = ((q_rec - qf) ** 2).sum(-1).mean(-1) + ((qd_rec - qdf) ** 2).sum(-1).mean(-1)
    z, zd = z.reshape(kk, b, h1, d), zd.reshape(kk, b, h1, d)
    lay = Layout(d=d, n_mlp=len(first.lnn.mass_net.layers), n_ae=len(first.ae.weights), alpha=act.alpha,
                 beta=act.beta, a=act.a, c=act.c, shift=act.shift, hold=hold, dt=dt)
    zp, zdp = FusedRollout.apply(lay, z[:, :, 0], zd[:, :, 0], tau.detach(), *lnn, *phi, *bias)
    l_lat = ((zdp[:, :, 1:] - zd[:, :, 1:]) ** 2).sum(-1).mean((-1, -2))
    _, qdp = lift_jet(zp[:, :, 1:].reshape(kk, -1, d), zdp[:, :, 1:].reshape(kk, -1, d), phi, bias, act)
    l_full = ((qdp - qd[:, :, 1:].reshape(kk, -1, n)) ** 2).sum(-1).mean(-1)
    with torch.no_grad():
        pos = ((zp[:, :, 1:] - z[:, :, 1:]) ** 2).sum(-1).mean((-1, -2))
    out = []
    for i, m in enumerate(models):
        wd = sum((p**2).sum() for p in m.lnn.parameters()) * wds[i]
        out.append(LossTerms(l_ae[i], l_lat[i], l_full[i], torch.as_tensor(wd, dtype=q.dtype),
                             {"latent_position": float(pos[i])}))
    return out
