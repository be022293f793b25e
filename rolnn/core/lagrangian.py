"""The latent geometric Lagrangian network (paper Sec. background_learning_ro_lnn, DESIGN section 4).

Mass and damping are SPD networks M(z) = Exp_I(sym(g_M(z))) = expm(S_M(z)), D(z) = expm(S_D(z))
(evaluated by `rolnn.core.geometry.expm_taylor`), the potential V(z) an MLP; 2 hidden layers of 32
Softplus units each; Xavier-normal weights (gain sqrt 2) and biases 1 (App. datasets-models-pendulum;
see ``SPD_OUTPUT_GAIN`` for our one change). The MLP Jacobians and the derivative of expm (block
Frechet identity) are in closed form, so the Euler-Lagrange terms need no nested autograd.
Batched: z, zd (B, d).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from rolnn.core.geometry import expm_taylor, sym_index, vec_to_sym

SPD_OUTPUT_GAIN = 0.1


class MLP(nn.Module):
    """Softplus MLP with a closed-form input Jacobian."""

    def __init__(self, n_in: int, hidden: tuple[int, ...], n_out: int, gain: float = math.sqrt(2.0),
                 bias: float = 1.0) -> None:
        super().__init__()
        sizes = (n_in, *hidden, n_out)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes, sizes[1:], strict=False))
        for lin in self.layers:
            nn.init.xavier_normal_(lin.weight, gain=gain)
            nn.init.constant_(lin.bias, bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for lin in self.layers[:-1]:
            x = nn.functional.softplus(lin(x))
        return self.layers[-1](x)

    def forward_jac(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Output (B, m) and Jacobian d out / d x (B, m, n_in)."""
        jac = None
        for lin in self.layers[:-1]:
            a = lin(x)
            x = nn.functional.softplus(a)
            ja = torch.sigmoid(a)[..., :, None] * (lin.weight if jac is None else lin.weight @ jac)
            jac = ja
        last = self.layers[-1]
        return last(x), last.weight @ jac

    def grad_scalar(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """For a scalar output: value (B,) and gradient (B, n_in), by a closed-form backward pass."""
        acts = []
        h = x
        for lin in self.layers[:-1]:
            a = lin(h)
            acts.append(a)
            h = nn.functional.softplus(a)
        out = self.layers[-1](h)[..., 0]
        g = self.layers[-1].weight[0].expand(h.shape)
        for lin, a in zip(reversed(self.layers[:-1]), reversed(acts), strict=True):
            g = (g * torch.sigmoid(a)) @ lin.weight
        return out, g


class LatentLNN(nn.Module):
    """Latent Lagrangian dynamics M(z) zdd + C(z, zd) zd + D(z) zd + g(z) = tau (eq. reducedequationsofmotion)."""

    def __init__(self, d: int, hidden: tuple[int, ...] = (32, 32), seed: int = 0) -> None:
        super().__init__()
        if d < 1:
            raise ValueError(f"latent dimension must be >= 1, got {d}")
        self.d = d
        self.hidden = tuple(hidden)
        p = d * (d + 1) // 2
        torch.manual_seed(seed)
        self.mass_net = MLP(d, self.hidden, p)
        self.damping_net = MLP(d, self.hidden, p)
        # Deviation from the paper's init (Xavier gain sqrt 2 everywhere): on our data it gave latent
        # mass matrices with condition numbers ~1e8 at epoch 0 and diverging rollouts; the SPD output
        # layers start with gain 0.1 (biases 1 as in the paper), so that M, D start well conditioned.
        for net in (self.mass_net, self.damping_net):
            nn.init.xavier_normal_(net.layers[-1].weight, gain=SPD_OUTPUT_GAIN)
        self.potential_net = MLP(d, self.hidden, 1)

    def _check(self, z: torch.Tensor, name: str = "z") -> None:
        if not isinstance(z, torch.Tensor) or z.ndim != 2 or z.shape[-1] != self.d:
            shape = tuple(z.shape) if isinstance(z, torch.Tensor) else type(z).__name__
            raise ValueError(f"{name} must be a tensor of shape (batch, {self.d}), got {shape}")

    # ------------------------------------------------------------------ parameters of the dynamics
    def mass_log(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """S(z) = sym(g_M(z)) (B, d, d) and dS/dz (B, d, d, d) with dS[..., k] = dS/dz_k."""
        v, jv = self.mass_net.forward_jac(z)
        return vec_to_sym(v, self.d), vec_to_sym(jv, self.d, dim=-2)

    def mass(self, z: torch.Tensor) -> torch.Tensor:
        """M(z) = expm(S(z)), SPD, (B, d, d)."""
        self._check(z)
        return expm_taylor(vec_to_sym(self.mass_net(z), self.d))[0]

    def mass_derivatives(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """M(z) (B, d, d) and dM/dz (B, d, d, d), dM[..., k] = dM/dz_k (block Frechet derivative)."""
        self._check(z)
        s, ds = self.mass_log(z)
        m, dm = expm_taylor(s, ds.permute(0, 3, 1, 2))
        return m, dm.permute(0, 2, 3, 1)

    def damping(self, z: torch.Tensor) -> torch.Tensor:
        """D(z) = expm(sym(g_D(z))), SPD, (B, d, d)."""
        self._check(z)
        return expm_taylor(vec_to_sym(self.damping_net(z), self.d))[0]

    def potential(self, z: torch.Tensor) -> torch.Tensor:
        """V(z), (B,)."""
        self._check(z)
        return self.potential_net(z)[..., 0]

    def gravity(self, z: torch.Tensor) -> torch.Tensor:
        """g(z) = dV/dz, (B, d)."""
        self._check(z)
        return self.potential_net.grad_scalar(z)[1]

    def coriolis(self, z: torch.Tensor, zd: torch.Tensor) -> torch.Tensor:
        """Christoffel Coriolis matrix C_ij = 1/2 sum_k (dM_ij/dz_k + dM_ik/dz_j - dM_jk/dz_i) zd_k, (B, d, d)."""
        self._check(zd, "zd")
        _, dm = self.mass_derivatives(z)
        return 0.5 * (torch.einsum("bijk,bk->bij", dm, zd) + torch.einsum("bikj,bk->bij", dm, zd)
                      - torch.einsum("bjki,bk->bij", dm, zd))

    def terms(self, z: torch.Tensor, zd: torch.Tensor) -> dict[str, torch.Tensor]:
        """M, the Coriolis force C zd, D, g at (z, zd) with two Frechet derivatives only:
        C zd = Mdot zd - 1/2 grad_z (zd^T M zd), Mdot = L(S, dS zd), grad_k = <dS_k, L(S, zd zd^T)>."""
        self._check(z)
        self._check(zd, "zd")
        s, ds = self.mass_log(z)
        sdot = torch.einsum("bijk,bk->bij", ds, zd)
        dirs = torch.stack([sdot, zd[:, :, None] * zd[:, None, :]], dim=1)
        m, frechet = expm_taylor(s, dirs)
        mdot, l_zz = frechet[:, 0], frechet[:, 1]
        grad_ke = torch.einsum("bijk,bij->bk", ds, l_zz)
        cor = (mdot @ zd[..., None])[..., 0] - 0.5 * grad_ke
        return {"M": m, "Czd": cor, "D": self.damping(z), "g": self.gravity(z)}

    def acceleration(self, z: torch.Tensor, zd: torch.Tensor, tau: torch.Tensor | None = None,
                     reference: bool = False, warm: dict | None = None) -> torch.Tensor:
        """zdd = M^-1 (tau - C zd - D zd - g) (eq. reducedequationsofmotion), (B, d).

        The default (training) path is one autograd node, :class:`LatentAccelerationNode`: the three networks and
        their backward written out, M and D by one symmetric eigendecomposition each in a compiled kernel;
        ``reference=True`` is the straightforward autograd path (Taylor exponential, block Frechet derivatives,
        ``linalg.solve``), kept as the oracle that the tests compare against (and used for tensors off the CPU,
        where the compiled kernels cannot run). Both give the same numbers (to
        round-off) and the same first-order gradients; the node supports no double backward. ``warm``: a dict
        that carries the eigenvectors from one call to the next (a rollout's RK4 stages), to start the
        eigen-solver near the answer; it changes the iteration count, not the result."""
        if not reference and z.device.type == "cpu":  # the kernels are CPU code; elsewhere the autograd path runs
            self._check(z)
            self._check(zd, "zd")
            if tau is not None:
                self._check(tau, "tau")
            nets = (self.mass_net, self.damping_net, self.potential_net)
            params = [p for net in nets for lin in net.layers for p in (lin.weight, lin.bias)]
            return LatentAccelerationNode.apply(self.d, len(self.mass_net.layers), warm, z, zd, tau, *params)
        t = self.terms(z, zd)
        rhs = -t["Czd"] - (t["D"] @ zd[..., None])[..., 0] - t["g"]
        if tau is not None:
            self._check(tau, "tau")
            rhs = rhs + tau
        return torch.linalg.solve(t["M"], rhs)

    def energy(self, z: torch.Tensor, zd: torch.Tensor) -> torch.Tensor:
        """1/2 zd^T M zd + V, (B,)."""
        self._check(zd, "zd")
        m = self.mass(z)
        return 0.5 * torch.einsum("bi,bij,bj->b", zd, m, zd) + self.potential(z)


def use_torch_threads() -> None:
    """Run the numba kernels on as many threads as torch uses (``torch.set_num_threads``). The first
    ``numba.set_num_threads`` starts numba's OpenMP pool, which resets the process's OpenMP thread count that torch
    reads: a process that had asked torch for one thread then ran torch and the kernels on two (measured: the
    benchmark's one-thread rows used 1.5 cores). The count torch had is restored."""
    from rolnn.core import kernels

    n = torch.get_num_threads()
    kernels.set_threads(n)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)


def _np(x: torch.Tensor, dtype: type) -> np.ndarray:
    """A C-contiguous numpy view (a copy only where needed) of x in ``dtype``."""
    return np.ascontiguousarray(x.detach().numpy(), dtype=dtype)


def _mlp_forward(x: torch.Tensor, params: list[torch.Tensor], mode: str) -> tuple[torch.Tensor | None,
                                                                                 torch.Tensor | None, list[tuple]]:
    """A softplus MLP (weights and biases alternating in ``params``) at x (B, n_in), without autograd (inside
    :class:`LatentAccelerationNode`). ``mode``: ``"value"`` (out, None), ``"jacobian"`` (out and the forward-mode
    Jacobian as tangents J[k] = d out / d x_k, (n_in, B, m): tangent-major, so that every product is one
    contiguous matrix product) or ``"gradient"`` (None and, for a scalar net, dV/dx (B, n_in) by a reverse sweep).
    Returns the two results and the tape for :func:`_mlp_backward`."""
    n_hidden = len(params) // 2 - 1
    tape = []
    tan = None
    for i in range(n_hidden):
        w, b = params[2 * i], params[2 * i + 1]
        a = torch.addmm(b, x, w.transpose(0, 1))
        sg = torch.sigmoid(a)
        x_next = nn.functional.softplus(a)
        pre = None
        if mode == "jacobian":
            if tan is None:
                pre = w.transpose(0, 1).contiguous()[:, None, :]  # (n_in, 1, out)
            else:
                k, bsz, width = tan.shape
                pre = (tan.reshape(k * bsz, width) @ w.transpose(0, 1)).reshape(k, bsz, -1)
            tan_next = sg[None] * pre
        tape.append((x, tan, pre, sg))
        x = x_next
        if mode == "jacobian":
            tan = tan_next
    w, b = params[-2], params[-1]
    tape.append((x, tan))
    if mode == "value":
        return torch.addmm(b, x, w.transpose(0, 1)), None, tape
    if mode == "jacobian":
        k, bsz, width = tan.shape
        return (torch.addmm(b, x, w.transpose(0, 1)),
                (tan.reshape(k * bsz, width) @ w.transpose(0, 1)).reshape(k, bsz, -1), tape)
    r = w[0] * tape[-2][3]  # reverse sweep: r_l = (r_{l+1} W_{l+1}) o sigma_l
    rs = [r]
    for i in reversed(range(n_hidden - 1)):
        r = (r @ params[2 * (i + 1)]) * tape[i][3]
        rs.append(r)
    tape.append(tuple(reversed(rs)))  # r_1 .. r_L
    return None, r @ params[0], tape


def _mlp_backward(params: list[torch.Tensor], tape: list[tuple], mode: str, g_out: torch.Tensor | None,
                  g_res: torch.Tensor | None) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Gradients (input (B, n_in), parameters) of <g_out, out> + <g_res, J or dV/dx> for :func:`_mlp_forward`:
    reverse sweeps through the values and the tangents (or the reverse chain of the gradient), with
    sigmoid' = sigmoid (1 - sigmoid)."""
    n_hidden = len(params) // 2 - 1
    grads: list[torch.Tensor] = [None] * len(params)  # type: ignore[list-item]
    if mode == "gradient":
        return _mlp_gradient_backward(params, tape, g_res)
    x_last, tan_last = tape[n_hidden]
    w = params[-2]
    g_w = g_out.transpose(0, 1) @ x_last
    g_x = g_out @ w
    g_tan = None
    if mode == "jacobian":
        k, bsz, p = g_res.shape
        g_flat = g_res.reshape(k * bsz, p)
        g_w = g_w + g_flat.transpose(0, 1) @ tan_last.reshape(k * bsz, -1)
        g_tan = (g_flat @ w).reshape(k, bsz, -1)
    grads[-2], grads[-1] = g_w, g_out.sum(0)
    for i in reversed(range(n_hidden)):
        w = params[2 * i]
        x_in, tan_in, pre, sg = tape[i]
        g_a = g_x * sg
        g_w = None
        if g_tan is not None:
            g_a = g_a + (g_tan * pre).sum(0) * (sg * (1.0 - sg))
            g_pre = g_tan * sg[None]
            if tan_in is None:  # first layer: pre = W^T, the input's tangents are the identity
                g_w = g_pre.sum(1).transpose(0, 1)
                g_tan = None
            else:
                k, bsz, width = g_pre.shape
                g_pre = g_pre.reshape(k * bsz, width)
                g_w = g_pre.transpose(0, 1) @ tan_in.reshape(k * bsz, -1)
                g_tan = (g_pre @ w).reshape(k, bsz, -1)
        g_wx = g_a.transpose(0, 1) @ x_in
        grads[2 * i], grads[2 * i + 1] = (g_wx if g_w is None else g_wx + g_w), g_a.sum(0)
        g_x = g_a @ w
    return g_x, grads


def _mlp_gradient_backward(params: list[torch.Tensor], tape: list[tuple], g_g: torch.Tensor
                           ) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Backward of the reverse-mode gradient g = r_1 W_1, r_L = w_out o sigma_L, r_l = (r_{l+1} W_{l+1}) o sigma_l."""
    n_hidden = len(params) // 2 - 1
    rs = tape[-1]
    grads: list[torch.Tensor] = [torch.zeros_like(x) for x in params]
    g_sigma: list[torch.Tensor] = [None] * n_hidden  # type: ignore[list-item]
    g_r = g_g @ params[0].transpose(0, 1)  # d/d r_1
    grads[0] = grads[0] + rs[0].transpose(0, 1) @ g_g
    for i in range(n_hidden):
        sg = tape[i][3]
        if i < n_hidden - 1:  # r_i = q_i o sigma_i, q_i = r_{i+1} W_{i+1}
            q = rs[i + 1] @ params[2 * (i + 1)]
            g_sigma[i] = g_r * q
            g_q = g_r * sg
            grads[2 * (i + 1)] = grads[2 * (i + 1)] + rs[i + 1].transpose(0, 1) @ g_q
            g_r = g_q @ params[2 * (i + 1)].transpose(0, 1)
        else:  # r_L = w_out o sigma_L
            w_out = params[-2][0]
            g_sigma[i] = g_r * w_out
            grads[-2] = grads[-2] + (g_r * sg).sum(0)[None]
    # the sigmoids depend on the pre-activations: a standard reverse sweep through the values
    g_x = None
    for i in reversed(range(n_hidden)):
        x_in, _, _, sg = tape[i]
        g_a = g_sigma[i] * (sg * (1.0 - sg))
        if g_x is not None:
            g_a = g_a + g_x * sg
        grads[2 * i] = grads[2 * i] + g_a.transpose(0, 1) @ x_in
        grads[2 * i + 1] = grads[2 * i + 1] + g_a.sum(0)
        g_x = g_a @ params[2 * i]
    return g_x, grads


class LatentAccelerationNode(torch.autograd.Function):
    """zdd = M^-1 (tau - C zd - D zd - g) (eq. reducedequationsofmotion) as one autograd node, the training path.

    Forward: the mass net with its forward-mode Jacobian (S, dS/dz), the damping net (S_D) and the potential net
    with its gradient (g = dV/dz, one reverse sweep), without autograd; then the compiled per-state kernel
    (:mod:`rolnn.core.kernels`, float64): S = U diag(l) U^T, M^-1 = U diag(e^-l) U^T, C zd = L(S, dS zd) zd -
    1/2 grad_z(zd^T M zd) with the Frechet derivatives L by Daleckii-Krein, D zd likewise. Backward in closed
    form: the kernel's adjoint (first and second divided differences of exp: no derivative of the
    eigendecomposition, which is singular at repeated eigenvalues), then the networks' reverse sweeps.
    Inputs: latent dimension d, layers per net, a warm-start dict or None, z, zd (B, d), tau (B, d) or None, then
    the weights and biases of
    the mass, damping and potential nets. First-order gradients only (no double backward).
    """

    @staticmethod
    def forward(ctx, d, n_layers, warm, z, zd, tau, *params):  # noqa: ANN001, ANN205
        from rolnn.core import kernels

        k = 2 * n_layers
        p_m, p_d, p_v = list(params[:k]), list(params[k:2 * k]), list(params[2 * k:])
        v_m, j_m, tape_m = _mlp_forward(z, p_m, "jacobian")
        v_d, _, tape_d = _mlp_forward(z, p_d, "value")
        _, grad_v, tape_v = _mlp_forward(z, p_v, "gradient")
        bsz = z.shape[0]
        idx = sym_index(d).numpy()
        dt = np.float64 if z.dtype == torch.float64 else np.float32
        vm, jm, vd, gv, zd_ = (_np(x, dt) for x in (v_m, j_m, v_d, grad_v, zd))
        tau_ = _np(tau, dt) if tau is not None else zd_
        lam, u, lam_d, u_d = np.empty((bsz, d)), np.empty((bsz, d, d)), np.empty((bsz, d)), np.empty((bsz, d, d))
        out = np.empty((bsz, d), dtype=dt)
        use_warm = warm is not None and warm.get("u") is not None and warm["u"].shape == u.shape
        u0, u0_d = (warm["u"], warm["u_d"]) if use_warm else (u, u_d)
        use_torch_threads()
        kernels.latent_acceleration_forward(idx, vm, jm, vd, gv, zd_, tau_, tau is not None, lam, u, lam_d, u_d, out,
                                            u0, u0_d, use_warm)
        if warm is not None:
            warm["u"], warm["u_d"] = u, u_d
        ctx.kernel_state = (idx, jm, zd_, lam, u, lam_d, u_d, out)
        ctx.tapes = (tape_m, tape_d, tape_v)
        ctx.params = (p_m, p_d, p_v)
        ctx.shape = (d, n_layers, tau is not None)
        return torch.from_numpy(out).to(z.dtype)

    @staticmethod
    def backward(ctx, a_bar):  # noqa: ANN001, ANN205
        from rolnn.core import kernels

        d, n_layers, has_tau = ctx.shape
        idx, jm, zd_, lam, u, lam_d, u_d, out = ctx.kernel_state
        bsz, p = zd_.shape[0], jm.shape[2]
        dt = out.dtype
        g = [np.empty((bsz, p), dt), np.empty((d, bsz, p), dt), np.empty((bsz, p), dt), np.empty((bsz, d), dt),
             np.empty((bsz, d), dt), np.empty((bsz, d), dt)]
        use_torch_threads()
        kernels.latent_acceleration_backward(idx, jm, zd_, lam, u, lam_d, u_d, out, _np(a_bar, dt), *g)
        g_vm, g_jm, g_vd, g_g, g_zd, g_tau = (torch.from_numpy(x) for x in g)
        tape_m, tape_d, tape_v = ctx.tapes
        p_m, p_d, p_v = ctx.params
        gz_m, gp_m = _mlp_backward(p_m, tape_m, "jacobian", g_vm, g_jm)
        gz_d, gp_d = _mlp_backward(p_d, tape_d, "value", g_vd, None)
        gz_v, gp_v = _mlp_backward(p_v, tape_v, "gradient", None, g_g)
        g_z = gz_m + gz_d + gz_v
        return (None, None, None, g_z, g_zd, g_tau if has_tau else None, *gp_m, *gp_d, *gp_v)


class ActuationNet(nn.Module):
    """Learned actuation B_theta(q): R^n -> R^{n x m} (MLP, 2 x 64 Softplus), for underactuated systems."""

    def __init__(self, n: int, m: int, hidden: tuple[int, ...] = (64, 64)) -> None:
        super().__init__()
        self.n, self.m = n, m
        self.net = MLP(n, hidden, n * m)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        if q.ndim != 2 or q.shape[-1] != self.n:
            raise ValueError(f"q must have shape (batch, {self.n}), got {tuple(q.shape)}")
        return self.net(q).reshape(q.shape[0], self.n, self.m)
