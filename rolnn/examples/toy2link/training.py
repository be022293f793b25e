"""Training of an RO-LNN on the toy system, and its ``python -m rolnn train --system toy`` entry point
(:func:`train_cli`, made one by ``rolnn.systems.register("toy", train_cli)``)."""

from __future__ import annotations

from pathlib import Path

from rolnn.core.model import ROLNN, ModelConfig
from rolnn.core.training import TrainSettings, make_windows, train

from .data import ToyScale, generate_dataset
from .mechanics import ToyPendulum

TOY_MODEL = ModelConfig(dims=(4, 3, 2), hidden=(16, 16), seed=0)
"""R^4 -> R^3 -> R^2 (the autoencoder's dims must not increase; d = 2, the pendulum's degrees of freedom)."""


def toy_settings(scale: ToyScale, **changes: object) -> TrainSettings:
    """Training settings for ``scale``: its windows and epochs, small batches, snapshots at the start only."""
    base = {"n_windows": scale.n_windows, "horizon": 10, "epochs": scale.epochs, "batch_size": 64,
            "checkpoint_every": scale.epochs, "snapshots": (0,), "seed": 0}
    return TrainSettings(**{**base, **changes})


def train_toy(out_dir: str | Path, scale: ToyScale | None = None, settings: TrainSettings | None = None, *,
              resume: bool = True, max_seconds: float | None = None,
              progress: bool = False) -> tuple[ROLNN, list[dict]]:
    """Generate the toy data of ``scale`` and train :data:`TOY_MODEL` on it into ``out_dir``."""
    scale = scale or ToyScale()
    s = settings or toy_settings(scale)
    system = ToyPendulum()
    ds = generate_dataset(system, scale, seed=s.seed)
    windows = make_windows(ds, s.n_windows, s.horizon, s.seed)
    return train(windows, out_dir, s, TOY_MODEL, resume=resume, max_seconds=max_seconds, progress=progress,
                 system={"name": "toy", "scale": scale.name})


def train_cli(args: object) -> tuple[int, list[dict]]:
    """``python -m rolnn train --system toy --out DIR``: the toy run (``--epochs`` replacing the scale's).
    Returns the planned epochs and the log."""
    if args.out is None:
        raise ValueError("the toy system has no committed run: give --out")
    scale = ToyScale()
    s = toy_settings(scale, **({"epochs": args.epochs, "checkpoint_every": args.epochs} if args.epochs else {}))
    max_seconds = None if args.max_minutes is None else 60 * args.max_minutes
    _, log = train_toy(args.out, scale, s, resume=not args.fresh, max_seconds=max_seconds)
    return s.epochs, log
