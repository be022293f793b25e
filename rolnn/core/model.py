"""The RO-LNN: biorthogonal autoencoder + latent geometric LNN (paper Sec. background_learning_ro_lnn).

Batched torch tensors throughout: q, qd, tau (B, n); z, zd (B, d).
Checkpoints are a state_dict of plain tensors (``<name>.pt``, loaded with ``weights_only=True``) and
a JSON of the config (``<name>.json``); ``data/checkpoints/MANIFEST.json`` records their sha256.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn

from rolnn.core.autoencoder import BiorthogonalAutoencoder
from rolnn.core.checkpoints import (
    best_snapshot,
    checkpoint_dir,
    manifest_path,
    record_in_manifest,
    relative_to_manifest,
    sha256_file,
    verify_checkpoint,
)
from rolnn.core.fused import fused_losses, fused_rollout, fused_supported
from rolnn.core.lagrangian import ActuationNet, LatentLNN


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of an RO-LNN (App. datasets-models-pendulum defaults)."""

    dims: tuple[int, ...] = (15, 12, 6, 3)
    hidden: tuple[int, ...] = (32, 32)
    activation_t: float = math.pi / 10
    seed: int = 0
    n_inputs: int | None = None  # m: with it, a learned actuation B_theta(q) (n x m) (Sec. method_part2)
    actuation_hidden: tuple[int, ...] = (64, 64)
    bar_input: bool = False
    """Ours (the puppet's wrist as a velocity input): the m inputs the model takes are the *integrals* of the
    commands (the bar's angles, q_bar' = u), the strings' pull d phi^T B_theta(phi(z)) q_bar; a command u enters
    only through them (:mod:`rolnn.systems.puppet.bar`). Needs ``n_inputs``."""

    def __post_init__(self) -> None:
        if self.bar_input and self.n_inputs is None:
            raise ValueError("ModelConfig.bar_input needs n_inputs (the bar's angles enter through B_theta)")

    def to_dict(self) -> dict:
        """The config as a dict; ``bar_input`` (added later) only where set, so that the runs recorded before it
        keep their records."""
        d = asdict(self)
        if not self.bar_input:
            del d["bar_input"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        return cls(dims=tuple(d["dims"]), hidden=tuple(d["hidden"]), activation_t=float(d["activation_t"]),
                   seed=int(d["seed"]), n_inputs=d.get("n_inputs"),
                   actuation_hidden=tuple(d.get("actuation_hidden", (64, 64))), bar_input=bool(d.get("bar_input")))


@dataclass
class LossTerms:
    """The terms of eq. loss_RO_LNN (each a mean over windows and horizon steps)."""

    ae: torch.Tensor
    lnn_latent: torch.Tensor
    lnn_full: torch.Tensor
    weight_decay: torch.Tensor
    extra: dict = field(default_factory=dict)
    acceleration: torch.Tensor | None = None
    """The acceleration term of a training change (TrainSettings.accel_weight), not part of ``total``."""
    effect: torch.Tensor | None = None
    """The input-effect term (TrainSettings.effect_weight, :mod:`rolnn.core.effect`), not part of ``total``."""

    @property
    def total(self) -> torch.Tensor:
        return self.ae + self.lnn_latent + self.lnn_full + self.weight_decay

    def as_floats(self) -> dict[str, float]:
        return {"total": float(self.total.detach()), "ae": float(self.ae.detach()),
                "lnn_latent": float(self.lnn_latent.detach()),
                "lnn_full": float(self.lnn_full.detach()), "weight_decay": float(self.weight_decay.detach())}


class ROLNN(nn.Module):
    """RO-LNN = (rho, phi) biorthogonal AE + latent LNN."""

    def __init__(self, autoencoder: BiorthogonalAutoencoder, lnn: LatentLNN, config: ModelConfig | None = None,
                 actuation: ActuationNet | None = None) -> None:
        super().__init__()
        if autoencoder.d != lnn.d:
            raise ValueError(f"autoencoder latent dimension {autoencoder.d} != LNN dimension {lnn.d}")
        self.ae = autoencoder
        self.lnn = lnn
        self.actuation = actuation
        self.n, self.d = autoencoder.n, autoencoder.d
        self.m = actuation.m if actuation is not None else None
        self.config = config or ModelConfig(dims=autoencoder.dims, hidden=lnn.hidden, n_inputs=self.m)

    @classmethod
    def from_config(cls, config: ModelConfig, dtype: torch.dtype = torch.float32) -> ROLNN:
        ae = BiorthogonalAutoencoder(config.dims, t=config.activation_t, seed=config.seed, dtype=dtype)
        lnn = LatentLNN(config.dims[-1], config.hidden, seed=config.seed).to(dtype)
        act = None
        if config.n_inputs is not None:
            act = ActuationNet(config.dims[0], config.n_inputs, config.actuation_hidden).to(dtype)
        return cls(ae, lnn, config, act)

    # ------------------------------------------------------------------ maps
    def _states(self, q: torch.Tensor, qd: torch.Tensor | None = None) -> None:
        """Clear errors for observed states of the wrong shape (..., n). (NaN states pass: a diverged run's NaN
        propagates to its code and is counted as diverged downstream.)"""
        for name, x in (("q", q), ("qd", qd)):
            if x is None:
                continue
            if x.ndim < 1 or x.shape[-1] != self.n:
                raise ValueError(f"{name} must have shape (batch, {self.n}) (n = {self.n} observed coordinates), "
                                 f"got {tuple(x.shape)}")
        if qd is not None and qd.shape != q.shape:
            raise ValueError(f"q and qd must have the same shape, got {tuple(q.shape)} and {tuple(qd.shape)}")

    def encode(self, q: torch.Tensor) -> torch.Tensor:
        """rho(q), (B, n) -> (B, d). A finite q whose code overflows (e.g. |q| ~ 1e300, far outside the training
        data) raises instead of returning NaN."""
        self._states(q)
        z = self.ae.encode(q)
        if not torch.isfinite(z).all() and (torch.isfinite(q).all(-1) & ~torch.isfinite(z).all(-1)).any():
            raise ValueError(f"the encoder overflows on q (max |q| = {q.abs().max().item():.3g}): the code of a state "
                             "this far outside the training data is not a number; check the state's units")
        return z

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """phi(z), (B, d) -> (B, n)."""
        return self.ae.decode(z)

    def encoder_jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """d rho(q), (B, n) -> (B, d, n)."""
        return self.ae.encoder_jacobian(q)

    def decoder_jacobian(self, z: torch.Tensor) -> torch.Tensor:
        """d phi(z), (B, d) -> (B, n, d)."""
        return self.ae.decoder_jacobian(z)

    def reduce(self, q: torch.Tensor, qd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """rho(q, qd) = (rho(q), d rho qd), q and qd (B, n) -> z and zd (B, d)."""
        self._states(q, qd)
        z, _, zd, _ = self.ae.encode_jet(q, qd, jacobian=False)
        return z, zd

    def lift(self, z: torch.Tensor, zd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """phi(z, zd) = (phi(z), d phi zd)."""
        q, _, qd, _ = self.ae.decode_jet(z, zd, jacobian=False)
        return q, qd

    def project(self, q: torch.Tensor, qd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The lifted AE projection Pi_AE(q, qd) = phi(rho(q, qd))."""
        return self.lift(*self.reduce(q, qd))

    def latent_force(self, z: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """tau_check = d phi(z)^T tau (eq. pullback_dynamic_parameters), (B, d)."""
        jac = self.decoder_jacobian(z)
        return (jac.transpose(-1, -2) @ tau[..., None])[..., 0]

    def latent_actuation(self, z: torch.Tensor) -> torch.Tensor:
        """The latent input matrix d phi(z)^T B_theta(phi(z)) (Sec. method_part2), (B, d, m)."""
        if self.actuation is None:
            raise ValueError("this RO-LNN has no actuation model (ModelConfig.n_inputs is None)")
        q, jac, _, _ = self.ae.decode_jet(z)
        return jac.transpose(-1, -2) @ self.actuation(q)

    def input_force(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """tau_check = d phi(z)^T B_theta(phi(z)) u for inputs u (B, m) (Sec. method_part2), (B, d)."""
        return (self.latent_actuation(z) @ u[..., None])[..., 0]

    def _pulled_back_force(self, z: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """The fast path's latent force: d phi(z)^T tau, or d phi(z)^T B_theta(phi(z)) u with learned actuation,
        by one decoder sweep and one vector-Jacobian product (the numbers of :meth:`latent_force` and
        :meth:`input_force`)."""
        q, slopes = self.ae.decode_with_slopes(z)
        if self.actuation is not None:
            f = (self.actuation(q) @ f[..., None])[..., 0]
        return self.ae.pullback(slopes, f)

    def latent_acceleration(self, z: torch.Tensor, zd: torch.Tensor, tau: torch.Tensor | None = None,
                            reference: bool = False, warm: dict | None = None) -> torch.Tensor:
        """Latent dynamics under a full-order force tau (B, n) pulled back by d phi^T or, for a model with
        learned actuation, under inputs u (B, m) through B_theta. ``reference`` selects the oracle path of
        :meth:`LatentLNN.acceleration`."""
        if tau is None:
            tau_l = None
        elif not reference:
            tau_l = self._pulled_back_force(z, tau)
        elif self.actuation is not None:
            tau_l = self.input_force(z, tau)
        else:
            tau_l = self.latent_force(z, tau)
        return self.lnn.acceleration(z, zd, tau_l, reference=reference, warm=warm)

    # ------------------------------------------------------------------ rollouts
    def rollout(self, z0: torch.Tensor, zd0: torch.Tensor, tau: torch.Tensor | None, dt: float,
                steps: int | None = None, hold: str = "force", reference: bool = False,
                fused: bool | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """RK4 latent rollout from (z0, zd0); tau (B, H, n), or inputs (B, H, m) for a model with learned
        actuation, held constant over each step (or None with ``steps``).

        ``hold="force"`` (default) holds the full-order force (or input) and pulls it back at every RK4 stage;
        ``hold="latent"`` pulls it back once per step, at the step's start, and holds the latent force: 4x fewer
        decoder Jacobians (and actuation evaluations), an O(dt) change of the model of the input.

        ``reference=True`` evaluates the latent dynamics by the oracle path (see :meth:`LatentLNN.acceleration`).

        ``fused`` (default: where gradients are off and the model has no learned actuation) runs the rollout by
        the compiled kernels of the training path (:func:`rolnn.core.fused.fused_rollout`), the same numbers to
        round-off and ~10x faster; ``fused=False`` asks for the stage-wise path.

        Returns z, zd of shape (B, H + 1, d), the initial state first."""
        if hold not in ("force", "latent"):
            raise ValueError(f"hold must be 'force' or 'latent', got {hold!r}")
        if tau is not None:
            width = self.m if self.actuation is not None else self.n
            if tau.ndim != 3 or tau.shape[-1] != width:
                raise ValueError(f"tau must have shape (batch, H, {width}), got {tuple(tau.shape)}")
            steps = tau.shape[1]
        if steps is None:
            raise ValueError("give tau (B, H, n) or the number of steps")
        if fused is None:
            fused = not (reference or torch.is_grad_enabled()) and fused_supported(self)
        if fused and not reference:
            if tau is None:
                tau = z0.new_zeros((z0.shape[0], steps, self.n))
            return fused_rollout(self, z0, zd0, tau, dt, hold)
        zs, zds = [z0], [zd0]
        z, zd = z0, zd0
        warm: dict = {}  # eigenvectors from stage to stage (fast path)
        for k in range(steps):
            f = None if tau is None else tau[:, k]
            if f is not None and hold == "latent":
                if not reference:
                    f_lat = self._pulled_back_force(z, f)
                else:
                    f_lat = self.input_force(z, f) if self.actuation is not None else self.latent_force(z, f)

                def acc(zz: torch.Tensor, vv: torch.Tensor, f_lat: torch.Tensor = f_lat) -> torch.Tensor:
                    return self.lnn.acceleration(zz, vv, f_lat, reference=reference, warm=warm)
            else:
                def acc(zz: torch.Tensor, vv: torch.Tensor, f: torch.Tensor | None = f) -> torch.Tensor:
                    return self.latent_acceleration(zz, vv, f, reference=reference, warm=warm)

            k1v, k1a = zd, acc(z, zd)
            k2v, k2a = zd + 0.5 * dt * k1a, acc(z + 0.5 * dt * k1v, zd + 0.5 * dt * k1a)
            k3v, k3a = zd + 0.5 * dt * k2a, acc(z + 0.5 * dt * k2v, zd + 0.5 * dt * k2a)
            k4v, k4a = zd + dt * k3a, acc(z + dt * k3v, zd + dt * k3a)
            z = z + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            zd = zd + dt / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
            zs.append(z)
            zds.append(zd)
        return torch.stack(zs, dim=1), torch.stack(zds, dim=1)

    # ------------------------------------------------------------------ loss
    def loss(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, dt: float,
             weight_decay: float = 0.0, hold: str = "force", reference: bool = False,
             fused: bool | None = None) -> LossTerms:
        """Eq. loss_RO_LNN on windows q, qd (B, H + 1, n), tau (B, H, n) (tau[:, j] acts on [t_j, t_j+1)).

        l_AE: |q~ - q|^2 + |q~dot - qdot|^2 with (q~, q~dot) = Pi_AE(q, qd), over the H + 1 samples;
        l_LNN,d: |zd_p(t_j) - d rho qd(t_j)|^2 and l_LNN,n: |d phi(z_p) zd_p - qd(t_j)|^2 for j = 1..H
        with (z_p, zd_p) the RK4 latent rollout from rho(q(t_0), qd(t_0)); plus w |theta_LNN|^2.

        ``reference=True`` computes the same loss by the straightforward autograd path (the oracle of the
        equivalence tests; 3-4x slower), the default by the fused path of :func:`rolnn.core.fused.fused_losses`
        (the whole rollout one autograd node) where it applies (no learned actuation, CPU), else by the stage-wise
        fast path of :meth:`LatentLNN.acceleration`; ``fused=False`` asks for the stage-wise path."""
        if q.ndim != 3:
            raise ValueError(f"expected q, qd (B, H+1, {self.n}); got {tuple(q.shape)}")
        b, h1, n = q.shape
        width = self.m if self.actuation is not None else self.n
        if n != self.n or qd.shape != q.shape or tau.shape != (b, h1 - 1, width):
            raise ValueError(f"expected q, qd (B, H+1, {self.n}) and tau (B, H, {width}); got "
                             f"{tuple(q.shape)}, {tuple(qd.shape)}, {tuple(tau.shape)}")
        if fused is None:
            fused = not reference and fused_supported(self)
        if fused:
            if reference:
                raise ValueError("reference=True and fused=True exclude each other")
            return fused_losses([self], q, qd, tau, dt, weight_decay, hold=hold)[0]
        qf, qdf = q.reshape(-1, n), qd.reshape(-1, n)
        reduce, lift = (self.reduce, self.lift) if reference else (self.ae.reduce_fast, self.ae.lift_fast)
        z, zd = reduce(qf, qdf)
        q_rec, qd_rec = lift(z, zd)
        l_ae = ((q_rec - qf) ** 2).sum(-1).mean() + ((qd_rec - qdf) ** 2).sum(-1).mean()
        z, zd = z.reshape(b, h1, self.d), zd.reshape(b, h1, self.d)
        zp, zdp = self.rollout(z[:, 0], zd[:, 0], tau, dt, hold=hold, reference=reference)
        l_lat = ((zdp[:, 1:] - zd[:, 1:]) ** 2).sum(-1).mean()
        _, qdp = lift(zp[:, 1:].reshape(-1, self.d), zdp[:, 1:].reshape(-1, self.d))
        l_full = ((qdp - qd[:, 1:].reshape(-1, n)) ** 2).sum(-1).mean()
        decayed = list(self.lnn.parameters())
        if self.actuation is not None:
            decayed += list(self.actuation.parameters())
        wd = sum((p**2).sum() for p in decayed) * weight_decay
        with torch.no_grad():
            pos = ((zp[:, 1:] - z[:, 1:]) ** 2).sum(-1).mean()
        return LossTerms(l_ae, l_lat, l_full, torch.as_tensor(wd, dtype=q.dtype), {"latent_position": float(pos)})

    def acceleration_loss(self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, tau: torch.Tensor
                          ) -> torch.Tensor:
        """Ours (a training change of DESIGN section 9, not in eq. loss_RO_LNN): the latent acceleration of the
        LNN under the pulled-back force, against the measured one d rho qdd + d2rho[qd, qd], mean over the
        windows' samples t_0 .. t_{H-1} (where tau is known): mean |zdd_LNN(rho(q, qd), d phi^T tau) - zdd|^2.

        For the true system this is zero for every force iff d rho = (J^T M J)^-1 J^T M: it asks for the
        M-orthogonal fibres directly, where the velocity terms see them only through 10 ms of rollout.
        q, qd, qdd (B, H + 1, n), tau (B, H, n) (inputs (B, H, m) with learned actuation)."""
        b, h1, n = q.shape
        if qdd.shape != q.shape or qd.shape != q.shape or tau.shape[:2] != (b, h1 - 1):
            raise ValueError(f"expected q, qd, qdd (B, H+1, {self.n}) and tau (B, H, .); got {tuple(q.shape)}, "
                             f"{tuple(qd.shape)}, {tuple(qdd.shape)}, {tuple(tau.shape)}")
        qs, qds, qdds = (x[:, :-1].reshape(-1, n) for x in (q, qd, qdd))
        z, _, zd, zdd = self.ae.encode_jet(qs, qds, jacobian=False, qdd=qdds)
        pred = self.latent_acceleration(z, zd, tau.reshape(b * (h1 - 1), -1))
        return ((pred - zdd) ** 2).sum(-1).mean()

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path, manifest: str | Path | None = None, meta: dict | None = None) -> Path:
        """Write ``<path>.pt`` (plain tensors) and ``<path>.json`` (config and ``meta``, e.g. the epoch) and record
        the sha256 of both in ``manifest`` (default: the MANIFEST.json of the folder or of a folder above it, else
        a new one beside the file). Returns the .pt path."""
        path = Path(path).with_suffix(".pt")
        path.parent.mkdir(parents=True, exist_ok=True)
        mpath = manifest_path(path, manifest, must_exist=False)
        relative_to_manifest(path, mpath)  # fail before writing anything if the manifest cannot list the file
        self.write_files(path, path.with_suffix(".json"), meta)
        record_in_manifest(path, mpath)
        record_in_manifest(path.with_suffix(".json"), mpath)
        return path

    def write_files(self, weights: Path, config: Path, meta: dict | None = None) -> None:
        """The two files of :meth:`save` (plain tensors; config, dtype and ``meta``) at the given paths, unrecorded
        (a checkpoint commit stages them under other names first)."""
        state = {k: v.detach().clone().contiguous() for k, v in self.state_dict().items()}
        torch.save(state, weights)
        info = {"config": self.config.to_dict(), "dtype": str(next(self.parameters()).dtype), **(meta or {})}
        Path(config).write_text(json.dumps(info, indent=2))

    @classmethod
    def load(cls, path: str | Path, manifest: str | Path | None = None, verify: bool = True,
             dtype: torch.dtype = torch.float64) -> ROLNN:
        """Load a checkpoint written by :meth:`save` (``weights_only=True``), checking the sha256 of the weights
        and of the config against the manifest (default: the MANIFEST.json of the checkpoint's folder or of a
        folder above it) unless ``verify=False``."""
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float64 (analysis, identity checks) or torch.float32 (training), "
                             f"got {dtype}: the encoder's re-projection and the SPD networks need a float of at least "
                             "single precision")
        path = Path(path).with_suffix(".pt")
        if not path.is_file():
            from rolnn.paths import root_hint

            raise FileNotFoundError(f"checkpoint {path} does not exist; train a model (rolnn.core.training) or "
                                    f"restore data/checkpoints from git{root_hint()}")
        meta_path = path.with_suffix(".json")
        if verify:
            verify_checkpoint(path, manifest)
            verify_checkpoint(meta_path, manifest)
        try:
            meta = json.loads(meta_path.read_text())
            config = ModelConfig.from_dict(meta["config"])
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"checkpoint config {meta_path} is missing or unreadable ({exc})") from exc
        state = torch.load(path, map_location="cpu", weights_only=True)
        _LOADED[str(path.resolve())] = sha256_file(path)
        model = cls.from_config(config, dtype=dtype)
        model.load_state_dict({k: v.to(dtype) for k, v in state.items()})
        # weights trained in float32 satisfy Psi^T Phi = I only to ~1e-7; re-project them at the loading
        # precision so that rho o phi = id holds to round-off (a change of the order of 1e-7)
        with torch.no_grad():
            for w in model.ae.weights:
                w.copy_(model.ae.manifold.projx(w))
        return model


_LOADED: dict[str, str] = {}
"""Every checkpoint :meth:`ROLNN.load` read in this process: resolved path -> sha256 of the weights file (the
provenance a chapter's results record, ``rolnn.paths.write_results``)."""


def loaded_models() -> dict[str, str]:
    """The checkpoints this process has loaded (:data:`_LOADED`), by path relative to the project root where they
    lie inside it (else absolute), with the sha256 of each weights file when it was read."""
    from rolnn.paths import project_root

    root = project_root().resolve()
    out = {}
    for path, sha in sorted(_LOADED.items()):
        p = Path(path)
        out[str(p.relative_to(root)) if p.is_relative_to(root) else path] = sha
    return out


def load_pretrained(name: str = "pendulum", snapshot: str = "final", dtype: torch.dtype = torch.float64) -> ROLNN:
    """The committed trained model ``data/checkpoints/<name>/<snapshot>.pt`` (e.g. "final", "epoch_0100").

    ``snapshot="best-available"`` gives "final" when the paper-scale training has finished and "latest"
    (the last committed state of an unfinished run) otherwise."""
    if snapshot == "best-available":
        snapshot = best_snapshot(name)[0]
    path = checkpoint_dir() / name / f"{snapshot}.pt"
    return ROLNN.load(path, manifest=checkpoint_dir() / "MANIFEST.json", dtype=dtype)
