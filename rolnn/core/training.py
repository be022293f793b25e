"""Training of the RO-LNN (App. datasets-models-pendulum): windows of H steps, RK4, Riemannian Adam.

A run writes into ``out_dir``: ``checkpoint.pt`` (model, optimizer, epoch; every ``checkpoint_every``
epochs, atomically), ``log.json`` (per-epoch loss terms), and model snapshots ``epoch_XXXX.pt`` at the
epochs of the angle histogram plus ``final.pt``. ``resume=True`` continues from ``checkpoint.pt``:
an interrupted run loses at most ``checkpoint_every`` epochs. Non-finite losses stop the run with an
error and leave the last good checkpoint in place.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import geoopt
import numpy as np
import torch
from tqdm import tqdm

from rolnn.core.checkpoints import (
    FolderLock,
    commit_files,
    manifest_path,
    move_run_aside,
    read_manifest,
    recover_commit,
    seed_run,
    verify_checkpoint,
)
from rolnn.core.choices import array_fingerprint, key_hash
from rolnn.core.effect import EffectPairs, input_effect_loss
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.paths import cache_dir

DT: float = 1e-3
"""The training (and simulation) time step [s] of App. datasets-models-pendulum; the systems' data use it."""


class RunArrays(Protocol):
    """What :func:`make_windows` reads of a data set: runs ``q, qd, qdd, tau`` of shape (N, K, n)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray


@dataclass(frozen=True)
class Runs:
    """Recorded runs of any mechanical system, the training data of an RO-LNN: observed ``q, qd, qdd`` and the
    applied generalized force ``tau`` (in q-coordinates), each (N runs, K samples, n), sampled every ``dt`` s."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    dt: float


def runs_from_arrays(q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float,
                     qdd: np.ndarray | None = None) -> Runs:
    """Your own data as training runs: ``q, qd, tau`` (N, K, n) or one run (K, n), sampled every ``dt`` s; ``qdd``
    from the velocities by central differences (``np.gradient``, second order) unless given. Clear errors for
    shapes that differ, too few samples, NaN or inf, or a bad ``dt``."""
    if not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be the positive sampling period [s], got {dt!r}")
    arrays = {"q": q, "qd": qd, "tau": tau, **({"qdd": qdd} if qdd is not None else {})}
    out = {}
    for name, a in arrays.items():
        a = np.asarray(a, dtype=float)
        a = a[None] if a.ndim == 2 else a
        if a.ndim != 3:
            raise ValueError(f"{name} must have shape (runs, samples, n) or (samples, n), got {np.shape(arrays[name])}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} holds NaN or inf: drop or repair those samples first")
        out[name] = a
    shapes = {k: v.shape for k, v in out.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"q, qd, tau (and qdd) must share one shape (runs, samples, n), got {shapes}")
    if out["q"].shape[1] < 3:
        raise ValueError(f"each run needs at least 3 samples, got {out['q'].shape[1]}")
    if "qdd" not in out:
        out["qdd"] = np.gradient(out["qd"], dt, axis=1)
    return Runs(out["q"], out["qd"], out["qdd"], out["tau"], float(dt))


@dataclass(frozen=True)
class TrainSettings:
    """Paper settings (App. datasets-models-pendulum) where it gives them; ours otherwise (marked)."""

    n_windows: int = 4000
    horizon: int = 10
    epochs: int = 2000
    lr_ae: float = 1.5e-2
    lr_lnn: float = 7e-4
    batch_size: int = 500  # ours: the paper does not give it
    weight_decay: float = 1e-5  # ours: w of eq. loss_RO_LNN, on the LNN parameters
    checkpoint_every: int = 10
    snapshots: tuple[int, ...] = (0, 10, 100, 500, 1000, 2000)
    stabilize: int = 10  # project the biorthogonal weights back onto the manifold every N steps
    seed: int = 0
    dt: float = DT
    hold: str = "force"  # how the RK4 rollout holds the input over a step (see ROLNN.rollout)
    amsgrad: bool = False  # the AMSGrad variant of (Riemannian) Adam, as in the authors' public code
    lnn_weight: float = 1.0  # ours (a training change of DESIGN section 9): weight of the two LNN terms against l_AE
    accel_weight: float = 0.0  # ours (a training change of DESIGN section 9): weight of ROLNN.acceleration_loss
    freeze_ae: bool = False  # ours (two-stage recipe, issue 30): AE lr 0 (moved only by re-projection round-off)
    effect_weight: float = 0.0  # ours (the puppet's input map): weight of rolnn.core.effect.input_effect_loss
    effect_batch: int = 64  # ours: counterfactual pairs per optimiser step for that term

    def __post_init__(self) -> None:
        for name in ("n_windows", "horizon", "epochs", "batch_size", "checkpoint_every", "effect_batch"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainSettings.{name} must be a positive int, got {v!r}")
        for name in ("lr_ae", "lr_lnn", "dt", "lnn_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"TrainSettings.{name} must be > 0, got {v}")
        for name in ("weight_decay", "accel_weight", "effect_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"TrainSettings.{name} must be >= 0, got {v}")
        if self.hold not in ("force", "latent"):
            raise ValueError(f"TrainSettings.hold must be 'force' or 'latent', got {self.hold!r}")

    def to_dict(self) -> dict:
        """The settings as a dict; the input-effect fields (added later) only where the term is on, so that the
        runs and caches keyed by settings before it keep their keys."""
        d = asdict(self)
        if self.effect_weight == 0.0 and self.effect_batch == 64:
            del d["effect_weight"], d["effect_batch"]
        return d


@dataclass
class Windows:
    """Training windows: q, qd (W, H + 1, n), tau (W, H, n), where they come from, the measured accelerations
    qdd (W, H + 1, n) where the data have them (for TrainSettings.accel_weight), and counterfactual pairs where
    the input-effect term is on (TrainSettings.effect_weight, :mod:`rolnn.core.effect`)."""

    q: torch.Tensor
    qd: torch.Tensor
    tau: torch.Tensor
    source: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=int))
    qdd: torch.Tensor | None = None
    effect: EffectPairs | None = None

    def __len__(self) -> int:
        return int(self.q.shape[0])


def make_windows(ds: RunArrays, n_windows: int, horizon: int, seed: int = 0,
                 dtype: torch.dtype = torch.float32) -> Windows:
    """Sample ``n_windows`` windows of ``horizon`` steps uniformly from the runs of a data set."""
    n_traj, k_len, _ = ds.q.shape
    if horizon >= k_len:
        raise ValueError(f"horizon {horizon} is not shorter than the runs ({k_len} samples)")
    rng = np.random.default_rng(seed)
    traj = rng.integers(0, n_traj, n_windows)
    start = rng.integers(0, k_len - horizon, n_windows)
    idx = start[:, None] + np.arange(horizon + 1)
    rows = traj[:, None]
    return Windows(q=torch.tensor(ds.q[rows, idx], dtype=dtype), qd=torch.tensor(ds.qd[rows, idx], dtype=dtype),
                   tau=torch.tensor(ds.tau[rows, idx[:, :horizon]], dtype=dtype),
                   source=np.stack([traj, start], axis=1), qdd=torch.tensor(ds.qdd[rows, idx], dtype=dtype))


def make_optimizer(model: ROLNN, s: TrainSettings) -> geoopt.optim.RiemannianAdam:
    """Riemannian Adam with two groups: the AE (biorthogonal weights and biases, lr 1.5e-2; 0 with ``s.freeze_ae``)
    and the LNN (7e-4); AMSGrad when ``s.amsgrad``."""
    return geoopt.optim.RiemannianAdam(
        [{"params": list(model.ae.parameters()), "lr": 0.0 if s.freeze_ae else s.lr_ae},
         {"params": list(model.lnn.parameters())
          + (list(model.actuation.parameters()) if model.actuation is not None else []), "lr": s.lr_lnn}],
        stabilize=s.stabilize, amsgrad=s.amsgrad,
    )


def _write_log(out_dir: Path, log: list[dict], meta: dict) -> None:
    tmp = out_dir / "log.json.tmp"
    tmp.write_text(json.dumps({"meta": meta, "epochs": log}, indent=1))
    os.replace(tmp, out_dir / "log.json")


def parameter_norms(model: ROLNN) -> dict[str, float]:
    """|theta| of each network of the latent model (``norm_potential``, ``norm_mass``, ``norm_damping`` and, with
    learned actuation, ``norm_actuation``): logged per epoch, since a network whose data gradient is smaller
    than its weight-decay gradient 2 w theta decays towards zero under Adam (seen on the puppet's potential)."""
    nets = {"potential": model.lnn.potential_net, "mass": model.lnn.mass_net, "damping": model.lnn.damping_net}
    if model.actuation is not None:
        nets["actuation"] = model.actuation
    with torch.no_grad():
        return {f"norm_{k}": float(torch.sqrt(sum((p.double() ** 2).sum() for p in net.parameters())))
                for k, net in nets.items()}


def evaluate(model: ROLNN, w: Windows, s: TrainSettings, batch: int = 1000) -> dict[str, float]:
    """Mean loss terms over all windows (no gradient); with the input-effect term on, that term over all pairs."""
    sums: dict[str, float] = {}
    with torch.no_grad():
        for i in range(0, len(w), batch):
            terms = model.loss(w.q[i:i + batch], w.qd[i:i + batch], w.tau[i:i + batch], s.dt, s.weight_decay,
                               hold=s.hold)
            _add_acceleration(terms, model, w, slice(i, i + batch), s)
            frac = min(batch, len(w) - i) / len(w)
            for k, v in {**terms.as_floats(), **terms.extra}.items():
                sums[k] = sums.get(k, 0.0) + frac * float(v)
        if s.effect_weight > 0.0 and w.effect is not None:
            sums["input_effect"] = float(input_effect_loss(model, w.effect, hold=s.hold))
    return sums


def _add_acceleration(terms: object, model: ROLNN, w: Windows, idx: object, s: TrainSettings) -> None:
    """With ``s.accel_weight`` > 0: ROLNN.acceleration_loss on the windows ``idx``, kept as a tensor in
    ``terms.acceleration`` for :func:`training_objective` and logged as ``acceleration`` (unweighted)."""
    if s.accel_weight == 0.0:
        return
    if w.qdd is None:
        raise ValueError("TrainSettings.accel_weight > 0 needs windows with measured accelerations (Windows.qdd); "
                         "build them with make_windows from a data set that has qdd")
    acc = model.acceleration_loss(w.q[idx], w.qd[idx], w.qdd[idx], w.tau[idx])
    terms.acceleration = acc
    terms.extra["acceleration"] = float(acc.detach())


def _add_effect(terms: object, model: ROLNN, w: Windows, s: TrainSettings, seed: list[int]) -> None:
    """With ``s.effect_weight`` > 0: :func:`rolnn.core.effect.input_effect_loss` on ``s.effect_batch`` pairs of
    ``w.effect`` drawn by ``seed``, kept in ``terms.effect`` for :func:`training_objective` and logged as
    ``input_effect`` (unweighted)."""
    if s.effect_weight == 0.0:
        return
    if w.effect is None:
        raise ValueError("TrainSettings.effect_weight > 0 needs counterfactual pairs in Windows.effect "
                         "(rolnn.core.effect.EffectPairs; for the puppet rolnn.systems.puppet.effects.effect_pairs)")
    if w.effect.u.shape[-1] != w.tau.shape[-1] or w.effect.q0.shape[-1] != w.q.shape[-1]:
        raise ValueError(f"the effect pairs (n = {w.effect.q0.shape[-1]}, inputs {w.effect.u.shape[-1]}) do not "
                         f"match the windows (n = {w.q.shape[-1]}, inputs {w.tau.shape[-1]})")
    eff = input_effect_loss(model, w.effect, w.effect.batch(s.effect_batch, seed), hold=s.hold)
    terms.effect = eff
    terms.extra["input_effect"] = float(eff.detach())


def training_objective(terms: object, s: TrainSettings) -> torch.Tensor:
    """What the optimiser minimises: eq. loss_RO_LNN (``terms.total``); with ``s.lnn_weight`` != 1 the two LNN
    terms weighted against l_AE, with ``s.accel_weight`` > 0 plus that weight times the acceleration term
    (training changes of DESIGN section 9), with ``s.effect_weight`` > 0 plus that weight times the input-effect
    term (ours; the log keeps the unweighted terms)."""
    obj = terms.total if s.lnn_weight == 1.0 else (
        terms.ae + s.lnn_weight * (terms.lnn_latent + terms.lnn_full) + terms.weight_decay)
    if s.accel_weight > 0.0:
        obj = obj + s.accel_weight * terms.acceleration
    if s.effect_weight > 0.0:
        obj = obj + s.effect_weight * terms.effect
    return obj


RESUMABLE_CHANGES = ("epochs", "checkpoint_every", "snapshots")
"""Settings that may differ between a checkpoint and the run that resumes it (e.g. to train longer)."""


def windows_sha256(windows: Windows) -> str:
    """sha256 of the training windows (q, qd, tau, as stored, and the effect pairs where present): what a
    resumed run must train on."""
    h = hashlib.sha256()
    for x in (windows.q, windows.qd, windows.tau):
        h.update(str(tuple(x.shape)).encode())
        h.update(x.detach().contiguous().numpy().tobytes())
    if windows.effect is not None:
        h.update(windows.effect.sha256().encode())
    return h.hexdigest()


WINDOWS_RTOL = 1e-6
"""How far (relative) the fingerprint of a resumed run's windows may be from the checkpoint's: the same data
regenerated on another machine differ in the last bits (MuJoCo and numpy on another CPU: about 1e-14 relative),
which changes the sha256 of the float32 windows but not the fingerprint beyond 1e-9; another seed, variant or
window count changes it at order 1."""


def windows_fingerprint(windows: Windows) -> list[float]:
    """A round-off-tolerant summary of the training windows: for q, qd and tau, 4 fixed random projections of all
    their values (float64; the projection is seeded, so the same windows give the same numbers anywhere). Two
    windows agree within :data:`WINDOWS_RTOL` only if their data agree to about that precision."""
    out: list[float] = []
    for i, x in enumerate((windows.q, windows.qd, windows.tau)):
        flat = x.detach().reshape(x.shape[0], -1)
        g = torch.Generator().manual_seed(1000 + i)
        r_feat = torch.randn(flat.shape[1], 4, generator=g, dtype=torch.float64)
        r_win = torch.randn(flat.shape[0], generator=g, dtype=torch.float64)
        proj, total = torch.zeros(4, dtype=torch.float64), 0.0
        for j in range(0, flat.shape[0], 256):  # in chunks: no float64 copy of all windows at once
            chunk = flat[j:j + 256].to(torch.float64)
            proj += r_win[j:j + 256] @ (chunk @ r_feat)
            total += float(chunk.abs().sum())
        out += [*proj.tolist(), total]
    return out


def fingerprints_agree(a: list[float], b: list[float], rtol: float = WINDOWS_RTOL) -> bool:
    """Whether two :func:`windows_fingerprint` s agree within ``rtol`` of the larger entry of each array's group."""
    if len(a) != len(b):
        return False
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = np.maximum(np.abs(x), np.abs(y)).reshape(-1, 5).max(axis=1, keepdims=True)
    return bool(np.all(np.abs(x - y).reshape(-1, 5) <= rtol * np.maximum(scale, 1e-300)))


def _read_checkpoint(path: Path, manifest: str | Path | None, adopt_unrecorded: bool) -> dict:
    if manifest is not None:
        listed = Path(path).resolve().relative_to(Path(manifest).resolve().parent).as_posix() in (
            read_manifest(Path(manifest)) if Path(manifest).is_file() else {})
        if listed:
            verify_checkpoint(path, manifest)
        elif not adopt_unrecorded:
            raise ValueError(f"{path} is not listed in {manifest}, so it cannot be verified; restore the run from git, "
                             "or, for a checkpoint written before checkpoints were recorded, resume once with "
                             "adopt_unrecorded=True (--adopt-unrecorded)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is reported the same way
        raise ValueError(f"cannot resume from {path} ({exc}); delete it to start afresh or restore it from "
                         "git") from exc
    if not isinstance(ck, dict) or not {"model", "optimizer", "epoch"} <= set(ck):
        raise ValueError(f"{path} is not a training checkpoint (model, optimizer, epoch); delete it to start afresh")
    return ck


def _as_json(x: object) -> object:
    return json.loads(json.dumps(x, default=list))


def _check_resume_record(path: Path, saved: dict, meta: dict, s: TrainSettings, adopt_unrecorded: bool) -> None:
    """Refuse to resume a checkpoint made with other settings, another model config or other training data."""
    if "train_settings" not in saved or "model_config" not in saved:
        raise ValueError(f"{path} has no record of its settings and model config, so a resume cannot be checked; "
                         "delete it to start afresh (resume=False, --fresh) or restore the run from git")
    now = _as_json(s.to_dict())
    # a setting added after the checkpoint was written had its default value there
    then = {**_as_json(TrainSettings().to_dict()), **saved["train_settings"]}
    changed = sorted(k for k, v in now.items() if k not in RESUMABLE_CHANGES and then.get(k) != v)
    if changed:
        raise ValueError(f"{path} was made with other settings ({', '.join(changed)}: "
                         f"{[then.get(k) for k in changed]} there, {[now[k] for k in changed]} now); "
                         "use another out_dir, or resume=False (--fresh) to start afresh")
    if _as_json(saved["model_config"]) != _as_json(meta["model_config"]):
        diff = sorted(k for k, v in _as_json(meta["model_config"]).items() if saved["model_config"].get(k) != v)
        raise ValueError(f"{path} was made with another model config (differs in {', '.join(diff)}); use another "
                         "out_dir, or resume=False (--fresh) to start afresh")
    if saved.get("resumed_on_regenerated_windows"):  # the record of earlier resumes is kept
        meta["resumed_on_regenerated_windows"] = list(saved["resumed_on_regenerated_windows"])
    if "windows_sha256" not in saved:
        if not adopt_unrecorded:
            raise ValueError(f"{path} records no hash of its training windows, so a resume cannot check the data; "
                             "resume once with adopt_unrecorded=True (--adopt-unrecorded) if the data are unchanged")
    elif saved["windows_sha256"] != meta["windows_sha256"]:
        other = (f"{path} was trained on other windows (sha256 {saved['windows_sha256'][:12]}... there, "
                 f"{meta['windows_sha256'][:12]}... now")
        if "windows_fingerprint" in saved:
            if not fingerprints_agree(saved["windows_fingerprint"], meta["windows_fingerprint"]):
                raise ValueError(f"{other}, and their fingerprints differ beyond round-off: another data seed, system "
                                 "variant or window count); use another out_dir, or resume=False (--fresh) to start "
                                 "afresh")
        elif not adopt_unrecorded:
            raise ValueError(f"{other}; the checkpoint records no round-off-tolerant fingerprint, so data regenerated "
                             "on another machine (last-bit differences) cannot be told from other data); resume once "
                             "with adopt_unrecorded=True (--adopt-unrecorded) if the data are those of the run, or "
                             "use another out_dir / resume=False (--fresh)")
        meta["resumed_on_regenerated_windows"] = [*meta.get("resumed_on_regenerated_windows", []), {
            "sha256_before": saved["windows_sha256"], "sha256_after": meta["windows_sha256"],
            "fingerprint_checked": "windows_fingerprint" in saved}]


def _restore_integer_steps(opt: torch.optim.Optimizer) -> None:
    """``Optimizer.load_state_dict`` turns geoopt's integer step counters into float32 tensors, which changes the
    bias corrections in the last bits; make them integers again so that a resumed run is bitwise the same."""
    for state in opt.state.values():
        if "step" in state and isinstance(state["step"], torch.Tensor):
            state["step"] = int(state["step"].item())


def _read_log(path: Path, epoch: int, ckpt_path: Path) -> list[dict]:
    """The epoch log up to ``epoch``, which must have an entry for every epoch 0 .. epoch."""
    try:
        entries = json.loads(path.read_text())["epochs"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"cannot read the training log {path} ({exc}) that belongs to {ckpt_path}; restore both "
                         "from git, or delete the checkpoint to start afresh") from exc
    log = [e for e in entries if int(e["epoch"]) <= epoch]
    if [int(e["epoch"]) for e in log] != list(range(epoch + 1)):
        last = int(entries[-1]["epoch"]) if entries else None
        raise ValueError(f"the training log {path} (last epoch {last}) does not cover the checkpoint's {epoch} epochs "
                         "without a gap: it is stale or from another run; restore both from git, or delete the "
                         "checkpoint to start afresh")
    return log


@dataclass
class RunSpec:
    """One training run of :func:`train_ensemble`: the arguments of :func:`train` for that run."""

    windows: Windows
    out_dir: str | Path
    settings: TrainSettings | None = None
    model_config: ModelConfig | None = None
    resume: bool = True
    manifest: str | Path | None = None
    system: dict | None = None
    adopt_unrecorded: bool = False
    init: ROLNN | None = None
    init_record: str | None = None


@dataclass
class RunResult:
    """What :func:`train_ensemble` returns per run: the model, its epoch log, and the error that stopped it (a
    non-finite loss; None when it trained on)."""

    model: ROLNN
    log: list[dict]
    error: str | None = None


class _Run:
    """The state of one run: its model and optimiser (restored from its checkpoint on a resume, with every check of
    :func:`train`), its log and record, and the writing of its checkpoints and snapshots."""

    def __init__(self, spec: RunSpec) -> None:
        self.out_dir = Path(spec.out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.lock = FolderLock(self.out_dir).__enter__()  # one writer per run folder, released by close()
        try:
            self._setup(spec)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the run folder for the next writer."""
        self.lock.__exit__()

    def _setup(self, spec: RunSpec) -> None:
        s = spec.settings or TrainSettings()
        cfg = spec.model_config or ModelConfig(seed=s.seed)
        self.s, self.cfg, self.windows, self.manifest = s, cfg, spec.windows, spec.manifest
        self.ckpt_path = self.out_dir / "checkpoint.pt"
        if spec.resume:
            recover_commit(self.out_dir, Path(spec.manifest) if spec.manifest is not None else None)
        else:
            moved = move_run_aside(self.out_dir, Path(spec.manifest) if spec.manifest is not None else None)
            if moved is not None:
                print(f"a fresh run in {self.out_dir}: the earlier run there was moved to {moved}")
        torch.manual_seed(s.seed)
        self.model = ROLNN.from_config(cfg)
        self.opt = make_optimizer(self.model, s)
        self.log: list[dict] = []
        self.start_epoch = 0
        meta = {"train_settings": s.to_dict(), "model_config": cfg.to_dict(), "n_windows": len(spec.windows)}
        if spec.system is not None:
            meta["system"] = spec.system
        meta["windows_sha256"] = windows_sha256(spec.windows)
        meta["windows_fingerprint"] = windows_fingerprint(spec.windows)
        if spec.init is not None:
            if spec.init.config.to_dict() != cfg.to_dict():
                raise ValueError("train(init=...) needs a model of the run's model config; pass "
                                 "model_config=init.config")
            self.model.load_state_dict(spec.init.state_dict())
            meta["init"] = spec.init_record or "a given model"
        self.meta = meta
        if spec.resume and self.ckpt_path.is_file():
            ck = _read_checkpoint(self.ckpt_path, spec.manifest, spec.adopt_unrecorded)
            saved = ck.get("meta") if isinstance(ck.get("meta"), dict) else {}
            _check_resume_record(self.ckpt_path, saved, meta, s, spec.adopt_unrecorded)
            try:
                self.model.load_state_dict(ck["model"])
                self.opt.load_state_dict(ck["optimizer"])
                self.start_epoch = int(ck["epoch"])
                for entry in meta.get("resumed_on_regenerated_windows", []):
                    entry.setdefault("epoch", self.start_epoch)
            except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is reported the same way
                raise ValueError(f"cannot resume from {self.ckpt_path} ({exc}); delete it to start afresh "
                                 "or restore it from git") from exc
            _restore_integer_steps(self.opt)
            self.log = _read_log(self.out_dir / "log.json", self.start_epoch, self.ckpt_path)
        self.epoch = self.start_epoch
        self.last_ckpt = self.start_epoch
        self.error: str | None = None

    def checkpoint(self, epoch: int) -> None:
        """The resumable state, the latest model and the log as one commit (:func:`commit_files`: staged, journaled,
        renamed, recorded): a kill at any point leaves the previous checkpoint or one that a resume completes."""
        d = self.out_dir
        staged = {self.ckpt_path: d / "checkpoint.pt.staged", d / "latest.pt": d / "latest.pt.staged",
                  d / "latest.json": d / "latest.json.staged", d / "log.json": d / "log.json.staged"}
        torch.save({"model": self.model.state_dict(), "optimizer": self.opt.state_dict(), "epoch": epoch,
                    "meta": self.meta}, staged[self.ckpt_path])
        self.model.write_files(staged[d / "latest.pt"], staged[d / "latest.json"], meta={"epoch": epoch})
        staged[d / "log.json"].write_text(json.dumps({"meta": self.meta, "epochs": self.log}, indent=1))
        manifest = Path(self.manifest) if self.manifest is not None else None
        if manifest is None:  # the model files are always recorded (in the folder's manifest), as ROLNN.save does
            commit_files({k: v for k, v in staged.items() if k.name.startswith("latest")},
                         manifest_path(d / "latest.pt", None, must_exist=False))
            commit_files({k: v for k, v in staged.items() if not k.name.startswith("latest")}, None)
        else:
            commit_files(staged, manifest)
        self.last_ckpt = epoch

    def snapshot(self, epoch: int) -> None:
        self.model.save(self.out_dir / f"epoch_{epoch:04d}.pt", manifest=self.manifest, meta={"epoch": epoch})

    def begin(self) -> None:
        """Epoch 0 of a fresh run: its snapshot and log entry."""
        if self.start_epoch == 0:
            if 0 in self.s.snapshots:
                self.snapshot(0)
            self.log.append({"epoch": 0, "seconds": 0.0, **evaluate(self.model, self.windows, self.s),
                             "biorthogonality": self.model.ae.biorthogonality_error(),
                             **parameter_norms(self.model)})

    def failure(self, epoch: int, bad: str) -> str:
        """The error of a run whose loss turned non-finite at ``epoch + 1``, also recorded in the run folder
        (``diverged.json``: the epoch, the last good checkpoint and the losses), so that what reads the run later
        (a sweep, a comparison of recipes) can tell a diverged run from one that ran out of time."""
        msg = (f"non-finite loss at epoch {epoch + 1} ({bad}); the last good checkpoint (epoch {self.last_ckpt}) "
               f"is kept in {self.ckpt_path}. Lower the learning rates or check the data.")
        record = self.out_dir / "diverged.json"
        tmp = record.with_name(record.name + ".tmp")
        tmp.write_text(json.dumps({"epoch": epoch + 1, "last_checkpoint": self.last_ckpt, "losses": bad,
                                   "message": msg}, indent=2))
        os.replace(tmp, record)
        return msg

    def finish(self) -> None:
        if self.log and self.log[-1]["epoch"] == self.s.epochs:
            self.model.save(self.out_dir / "final.pt", manifest=self.manifest, meta={"epoch": self.s.epochs})
            _write_log(self.out_dir, self.log, self.meta)


_SHARED_SETTINGS = ("n_windows", "horizon", "batch_size", "dt", "hold")
"""The settings that the runs of one ensemble share (one batched step for all): the windows' shape and count, the
batch, the step and how the force is held. Seeds, learning rates, AMSGrad, weight decay, loss weights and epochs
may differ."""


def _check_ensemble(runs: list[_Run]) -> None:
    first = runs[0]
    for r in runs[1:]:
        diff = [k for k in _SHARED_SETTINGS if getattr(r.s, k) != getattr(first.s, k)]
        if diff:
            raise ValueError(f"the runs of an ensemble share {', '.join(_SHARED_SETTINGS)}; {r.out_dir} differs from "
                             f"{first.out_dir} in {', '.join(diff)}")
        arch = ("dims", "hidden", "activation_t", "n_inputs", "actuation_hidden")
        if any(getattr(r.cfg, k) != getattr(first.cfg, k) for k in arch):
            raise ValueError(f"the runs of an ensemble share one architecture; {r.out_dir} differs from "
                             f"{first.out_dir}")
        if tuple(r.windows.q.shape) != tuple(first.windows.q.shape):
            raise ValueError(f"the runs of an ensemble need windows of one shape; {r.out_dir} has "
                             f"{tuple(r.windows.q.shape)}, {first.out_dir} {tuple(first.windows.q.shape)}")


def _batch_losses(runs: list[_Run], idxs: list[torch.Tensor], step: int = 0) -> list:
    """The loss terms of every run on its batch: one fused pass for all where the path covers the architecture
    (:func:`rolnn.core.fused.fused_losses`), else each model's own ``ROLNN.loss``."""
    from rolnn.core.fused import fused_losses, fused_supported

    s = runs[0].s
    if len(runs) > 1 and all(fused_supported(r.model) for r in runs):
        q = torch.stack([r.windows.q[i] for r, i in zip(runs, idxs, strict=True)])
        qd = torch.stack([r.windows.qd[i] for r, i in zip(runs, idxs, strict=True)])
        tau = torch.stack([r.windows.tau[i] for r, i in zip(runs, idxs, strict=True)])
        terms = fused_losses([r.model for r in runs], q, qd, tau, s.dt, [r.s.weight_decay for r in runs], s.hold)
    else:
        terms = [r.model.loss(r.windows.q[i], r.windows.qd[i], r.windows.tau[i], s.dt, r.s.weight_decay, hold=s.hold)
                 for r, i in zip(runs, idxs, strict=True)]
    for t, r, i in zip(terms, runs, idxs, strict=True):
        _add_acceleration(t, r.model, r.windows, i, r.s)
        _add_effect(t, r.model, r.windows, r.s, [r.s.seed, r.epoch, step])
    return terms


def _train_runs(runs: list[_Run], max_seconds: float | None, progress: bool, raise_errors: bool) -> None:
    """The epoch loop of :func:`train` and :func:`train_ensemble`: every round, each unfinished run does its next
    epoch (its own permutation of its own windows), all runs' batches in one pass and one backward, each run's
    optimiser stepping its own parameters; checkpoints, snapshots and logs per run, as for a run alone."""
    _check_ensemble(runs)
    for r in runs:
        r.begin()
    t_start = time.perf_counter()
    active = [r for r in runs if r.epoch < r.s.epochs]
    total = max((r.s.epochs - r.epoch for r in active), default=0)
    label = "RO-LNN training" if len(runs) == 1 else f"RO-LNN training ({len(runs)} runs)"
    bar = tqdm(total=total, desc=label, disable=not progress,
               initial=0 if len(runs) > 1 else runs[0].start_epoch)
    if len(runs) == 1:
        bar.total = runs[0].s.epochs
    s0 = runs[0].s
    while active:
        t0 = time.perf_counter()
        perms = [np.random.default_rng([r.s.seed, r.epoch]).permutation(len(r.windows)) for r in active]
        sums: list[dict[str, float]] = [{} for _ in active]
        failed: dict[int, str] = {}
        for i in range(0, len(active[0].windows), s0.batch_size):
            live = [j for j in range(len(active)) if j not in failed]
            if not live:
                break
            idxs = [torch.as_tensor(perms[j][i:i + s0.batch_size]) for j in live]
            bad: dict[int, str] = {}
            try:
                terms = _batch_losses([active[j] for j in live], idxs, i)
            except FloatingPointError:  # raised inside the dynamics (e.g. expm of NaN): find the run(s), alone
                terms = []
                for j, idx in zip(live, idxs, strict=True):
                    try:
                        terms += _batch_losses([active[j]], [idx], i)
                    except FloatingPointError as exc:
                        bad[j] = str(exc)
                        terms.append(None)
            objectives = [None if t is None else training_objective(t, active[j].s)
                          for t, j in zip(terms, live, strict=True)]
            bad.update({j: str({**t.as_floats(), **t.extra}) for t, o, j in zip(terms, objectives, live, strict=True)
                        if o is not None and not torch.isfinite(o)})
            for j, why in bad.items():
                failed[j] = active[j].failure(active[j].epoch, why)
                if raise_errors:
                    raise FloatingPointError(failed[j])
            keep = [(t, o, j) for t, o, j in zip(terms, objectives, live, strict=True) if j not in bad]
            if not keep:
                continue
            for _, _, j in keep:
                active[j].opt.zero_grad(set_to_none=True)
            torch.stack([o for _, o, _ in keep]).sum().backward()
            for t, _, j in keep:
                active[j].opt.step()
                frac = len(idxs[live.index(j)]) / len(active[j].windows)
                for k, v in {**t.as_floats(), **t.extra}.items():
                    sums[j][k] = sums[j].get(k, 0.0) + frac * float(v)
        seconds = time.perf_counter() - t0
        out_of_time = max_seconds is not None and time.perf_counter() - t_start > max_seconds
        for j, r in enumerate(active):
            if j in failed:
                r.error = failed[j]
                continue
            r.epoch += 1
            entry = {"epoch": r.epoch, "seconds": seconds, **sums[j],
                     "biorthogonality": r.model.ae.biorthogonality_error(), **parameter_norms(r.model)}
            if len(runs) > 1:
                entry["ensemble"] = len(active) - len(failed)  # the runs that shared this epoch's wall time
            r.log.append(entry)
            if r.epoch in r.s.snapshots:
                r.snapshot(r.epoch)
            if r.epoch % r.s.checkpoint_every == 0 or r.epoch == r.s.epochs or out_of_time:
                r.checkpoint(r.epoch)
        bar.update(1)
        if len(active) == 1 and "total" in sums[0]:
            bar.set_postfix(loss=f"{sums[0]['total']:.3g}")
        active = [r for j, r in enumerate(active) if j not in failed and r.epoch < r.s.epochs]
        if out_of_time:
            break
    bar.close()
    for r in runs:
        if r.error is None:
            r.finish()


def train_ensemble(specs: list[RunSpec], *, max_seconds: float | None = None, progress: bool = True
                   ) -> list[RunResult]:
    """Train (or continue) K runs of one architecture together: each run is what :func:`train` would make of its
    spec (its own seed, windows, learning rates, checkpoints, snapshots, log and manifest entries; a resume checks
    each as :func:`train` does), but each optimiser step evaluates all K batches in one fused pass
    (:func:`rolnn.core.fused.fused_losses`) and one backward. Each run's losses and gradients are those it would
    have alone, to round-off (``tests/test_fastpath.py``). The runs share ``n_windows``, ``horizon``,
    ``batch_size``, ``dt`` and ``hold``; runs may resume at different epochs and have different epoch counts.
    A run whose loss turns non-finite stops (its last checkpoint kept; its error in its :class:`RunResult`)
    while the others train on; the log's ``seconds`` is the wall time of each epoch shared by ``ensemble`` runs."""
    if not specs:
        raise ValueError("train_ensemble needs at least one RunSpec")
    outs = [Path(sp.out_dir).resolve() for sp in specs]
    if len(set(outs)) != len(outs):
        raise ValueError("the runs of an ensemble need one out_dir each")
    runs: list[_Run] = []
    try:
        for sp in specs:
            runs.append(_Run(sp))
        _train_runs(runs, max_seconds, progress, raise_errors=False)
    finally:
        for r in runs:
            r.close()
    return [RunResult(r.model, r.log, r.error) for r in runs]


def train(
    windows: Windows,
    out_dir: str | Path,
    settings: TrainSettings | None = None,
    model_config: ModelConfig | None = None,
    *,
    resume: bool = True,
    max_seconds: float | None = None,
    manifest: str | Path | None = None,
    progress: bool = True,
    system: dict | None = None,
    adopt_unrecorded: bool = False,
    init: ROLNN | None = None,
    init_record: str | None = None,
) -> tuple[ROLNN, list[dict]]:
    """Train (or continue training) an RO-LNN on ``windows``; returns the model and the epoch log.

    ``max_seconds`` stops cleanly (after a checkpoint) once exceeded, for runs done in parts. ``system``: what
    the windows come from (e.g. the pendulum variant and its parameters), recorded in the log.

    A resume checks, and refuses with a message on a mismatch: the checkpoint's sha256 (with a ``manifest``), its
    record of the settings (only ``RESUMABLE_CHANGES`` may differ), of the model config and of the training
    windows (sha256; where that differs, e.g. the data regenerated on another machine, their round-off-tolerant
    :func:`windows_fingerprint` must agree within :data:`WINDOWS_RTOL`, and the resume is recorded in the log's
    ``resumed_on_regenerated_windows``), and that ``log.json`` covers every epoch up to the checkpoint.
    ``adopt_unrecorded=True`` accepts, once, a checkpoint written before these records existed (no windows hash or
    fingerprint, not in the manifest); the records are written from then on. A resumed run on the same windows is
    bitwise the uninterrupted one.

    ``init``: a model of the same config whose weights a fresh run starts from (a fine-tune; the optimiser starts
    afresh), described by ``init_record`` in the run's record; a resume continues its own checkpoint instead.

    Several runs at once: :func:`train_ensemble`.
    """
    run = _Run(RunSpec(windows, out_dir, settings, model_config, resume, manifest, system, adopt_unrecorded, init,
                       init_record))
    try:
        _train_runs([run], max_seconds, progress, raise_errors=True)
    finally:
        run.close()
    return run.model, run.log


def train_cached(windows: Windows, settings: TrainSettings, model_config: ModelConfig, name: str = "run",
                 progress: bool = False, system: dict | None = None) -> tuple[ROLNN, list[dict], Path]:
    """:func:`train` into a folder of the data cache keyed by the content of the windows, the settings and the
    model (``<cache>/runs/<name>-<key>``): the same training asked for again resumes its finished run at once
    instead of training again, and a changed one gets a folder of its own. A run published with the code
    (:func:`rolnn.core.checkpoints.publish_run`, ``data/checkpoints/runs/``) seeds the cache on a fresh clone. Returns
    the model (float32, as trained), its log and the folder."""
    key = key_hash({"windows": [array_fingerprint(t.numpy()) for t in (windows.q, windows.qd, windows.qdd,
                                                                         windows.tau)],
                    "settings": settings.to_dict(), "model": model_config.to_dict()})
    out = cache_dir() / "runs" / f"{name}-{key}"
    seed_run(out)  # a published (committed) run of the same definition: read, not trained again
    model, log = train(windows, out, settings, model_config, progress=progress, system=system)
    return model, log, out
