"""The committed RO-LNN run of the puppet (App. datasets-models, with learned actuation): its settings, the windows of
the interpolated recording, and the training entry point (``python -m rolnn train --system puppet``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from rolnn.core.checkpoints import checkpoint_dir
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.core.training import DT, TrainSettings, Windows, train
from rolnn.systems.puppet.bar import command_integral
from rolnn.systems.puppet.data import generate_puppet_dataset, run_command

PUPPET_RUN = "puppet"


PUPPET_SETTINGS = TrainSettings(n_windows=2000, epochs=4800, snapshots=(0, 10, 100, 500, 1000, 2000, 4800),
                                hold="latent", weight_decay=0.0)
"""App. datasets-models (puppet): 2000 windows, up to 4800 epochs; ours: the latent force held per step, and
w = 0 in eq. loss_RO_LNN (the paper gives no value). With the pendulum's w = 1e-5 the puppet's potential network
collapsed: on these 10 ms windows its data gradient (1e-4 at epoch 10, 6e-6 at epoch 500) is no larger than
the decay gradient 2 w theta (2e-4, 2e-5), Adam follows the decay, and |theta_V| fell from 11.7 to 1.0 by
epoch 500, leaving |g(z)| ~ 1e-8 at epoch 1000 and 1e-57 at 1786 (every state an equilibrium of the model)."""


PUPPET_MODEL = ModelConfig(dims=(351, 128, 64, 32, 6), n_inputs=3)


def train_puppet(out_dir: str | Path | None = None, settings: TrainSettings | None = None, *, resume: bool = True,
                 max_seconds: float | None = None, progress: bool = True, adopt_unrecorded: bool = False
                 ) -> tuple[ROLNN, list[dict]]:
    """The puppet RO-LNN with learned actuation (AE 351-128-64-32-6, latent LNN 2 x 32, B_theta 2 x 64) on
    windows of the interpolated 4 Hz recording (default output: data/checkpoints/puppet/)."""
    s = settings or PUPPET_SETTINGS
    out = Path(out_dir) if out_dir is not None else checkpoint_dir() / PUPPET_RUN
    windows = make_puppet_windows(generate_puppet_dataset(progress=progress), s.n_windows, s.horizon, s.dt, s.seed)
    return train(windows, out, s, PUPPET_MODEL, resume=resume, max_seconds=max_seconds,
                 manifest=out.parent / "MANIFEST.json", progress=progress, system={"name": "puppet"},
                 adopt_unrecorded=adopt_unrecorded)


def make_puppet_windows(ds: object, n_windows: int = 2000, horizon: int = 10, dt: float = DT, seed: int = 0,
                        dtype: torch.dtype = torch.float32, bar_input: bool = False) -> Windows:
    """Windows of the puppet data on the training grid (the 4 Hz recording interpolated to ``dt``,
    App. datasets-models): q, qd (W, H + 1, 351) and the inputs u (W, H, 3) in the ``tau`` slot; with
    ``bar_input`` the bar's angles there instead (ours: q_bar = int u dt of each run's command at each step's
    start, :func:`rolnn.systems.puppet.bar.command_integral`; the same windows otherwise)."""
    rng = np.random.default_rng(seed)
    n_runs = ds.q_rec.shape[0]
    t_max = ds.t_rec[-1] - (horizon + 1) * dt
    runs = rng.integers(0, n_runs, n_windows)
    starts = rng.uniform(0.0, t_max, n_windows)
    q = np.empty((n_windows, horizon + 1, ds.q_rec.shape[-1]))
    qd = np.empty_like(q)
    u = np.empty((n_windows, horizon, 3))
    offsets = np.arange(horizon + 1) * dt
    bars = _bar_angles(ds) if bar_input else None
    for r in range(n_runs):
        sel = np.flatnonzero(runs == r)
        if sel.size == 0:
            continue
        times = (starts[sel, None] + offsets).ravel()
        qi, qdi, ui = ds.interpolate(times, runs=np.array([r]))
        q[sel] = qi[0].reshape(sel.size, horizon + 1, -1)
        qd[sel] = qdi[0].reshape(sel.size, horizon + 1, -1)
        u[sel] = ui[0].reshape(sel.size, horizon + 1, 3)[:, :horizon]
        if bars is not None:
            t_grid, theta = bars[r]
            at = np.stack([np.interp(times, t_grid, theta[:, i]) for i in range(3)], axis=-1)
            u[sel] = at.reshape(sel.size, horizon + 1, 3)[:, :horizon]
    return Windows(q=torch.tensor(q, dtype=dtype), qd=torch.tensor(qd, dtype=dtype), tau=torch.tensor(u, dtype=dtype),
                   source=np.stack([runs, np.round(starts / dt).astype(int)], axis=1))


def _bar_angles(ds: object) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per run of ``ds``: the physics grid and q_bar on it (:func:`rolnn.systems.puppet.bar.command_integral` of
    the run's command)."""
    duration, h = float(ds.meta["duration"]), float(ds.meta["params"]["timestep"])
    return [command_integral(run_command(tuple(c), duration), duration, h) for c in ds.combos]


def train_cli(args: object) -> tuple[int, list[dict]]:
    """``python -m rolnn train --system puppet``: the committed run (PUPPET_SETTINGS), ``--epochs`` replacing
    its 4800. Returns the planned epochs and the log."""
    if args.variant != "paper":
        raise ValueError(f"the puppet has no variant {args.variant!r} (only the paper's set-up)")
    if getattr(args, "recipe", None) is not None or getattr(args, "seed", None) is not None:
        raise ValueError("--recipe and --seed are the pendulum's recipe study; the puppet has its ablations "
                         "(python -m rolnn.systems.puppet.ablations)")
    s = TrainSettings(**{**PUPPET_SETTINGS.to_dict(),
                         "epochs": args.epochs if args.epochs is not None else PUPPET_SETTINGS.epochs})
    max_seconds = None if args.max_minutes is None else 60 * args.max_minutes
    _, log = train_puppet(args.out, s, resume=not args.fresh, max_seconds=max_seconds,
                          adopt_unrecorded=args.adopt_unrecorded)
    return s.epochs, log
