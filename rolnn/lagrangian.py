"""The latent geometric Lagrangian network (paper Sec. background_learning_ro_lnn, DESIGN section 4).

Mass and damping are SPD networks M(z) = Exp_I(sym(g_M(z))) = expm(S_M(z)), D(z) = expm(S_D(z))
(evaluated by `rolnn.geometry.expm_taylor`), the potential V(z) an MLP; 2 hidden layers of 32
Softplus units each; Xavier-normal weights (gain sqrt 2) and biases 1 (App. datasets-models-pendulum;
see ``SPD_OUTPUT_GAIN`` for our one change). The MLP Jacobians and the derivative of expm (block
Frechet identity) are in closed form, so the Euler-Lagrange terms need no nested autograd.
Batched: z, zd (B, d).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from rolnn.geometry import expm_taylor, vec_to_sym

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

    def acceleration(self, z: torch.Tensor, zd: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        """zdd = M^-1 (tau - C zd - D zd - g) (eq. reducedequationsofmotion), (B, d)."""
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
