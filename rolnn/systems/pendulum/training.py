"""The committed RO-LNN runs of the augmented pendulum (App. datasets-models-pendulum): their settings and the
training entry point (``python -m rolnn train --system pendulum [--variant coupled]``).
"""

from __future__ import annotations

from pathlib import Path

from rolnn.core.checkpoints import checkpoint_dir
from rolnn.core.model import ROLNN
from rolnn.core.training import TrainSettings, make_windows, train
from rolnn.systems.pendulum.config import PAPER_SCALE, PENDULUM_RUNS, PendulumScale, pendulum_params
from rolnn.systems.pendulum.data import generate_dataset

PENDULUM_RUN = "pendulum"


PAPER_PENDULUM_SETTINGS = TrainSettings(batch_size=128, amsgrad=True, epochs=3000,
                                        snapshots=(0, 10, 100, 250, 500, 750, 1000, 1250, 1500, 1750, 2000, 2250,
                                                   2500, 2750, 3000))
"""The `paper` variant's run (issue: the paper's own benchmark): the paper's learning rates, windows and horizon;
where the paper is silent, the authors' public code (train_ro_lnn.py): batch 128 and AMSGrad. Snapshots every 250
epochs, to follow the residual angle, which converges far more slowly than the loss. The paper's 2000 epochs,
continued by the convergence rule (continue while the loss falls by more than 5 % over the last 20 % of the
epochs or the median residual angle by more than 1 deg per 250 epochs): at epoch 2000 the loss had fallen by
9.6 % since epoch 1600 (the angle by 0.4 deg since 1750), at epoch 2500 by 9.7 % since 2000 (the angle by 0.3 deg
since 2250): continued to 3000."""


def train_pendulum(out_dir: str | Path | None = None, settings: TrainSettings | None = None, *,
                   scale: PendulumScale = PAPER_SCALE, resume: bool = True, max_seconds: float | None = None,
                   progress: bool = True, variant: str = "paper", adopt_unrecorded: bool = False
                   ) -> tuple[ROLNN, list[dict]]:
    """The paper-scale training of App. datasets-models-pendulum on the training set of the pendulum ``variant``
    (default output: the committed run of the variant, ``data/checkpoints/<config.PENDULUM_RUNS[variant]>/``,
    manifest ``data/checkpoints/MANIFEST.json``; default settings: PAPER_PENDULUM_SETTINGS for ``paper``,
    TrainSettings() (batch 500, Adam), those of the committed run, for ``coupled``)."""
    params = pendulum_params(variant)
    s = settings or (PAPER_PENDULUM_SETTINGS if variant == "paper" else TrainSettings())
    out = Path(out_dir) if out_dir is not None else checkpoint_dir() / PENDULUM_RUNS[variant]
    ds = generate_dataset(scale.train_set, params, progress=progress)
    windows = make_windows(ds, s.n_windows, s.horizon, s.seed)
    manifest = out.parent / "MANIFEST.json"
    return train(windows, out, s, resume=resume, max_seconds=max_seconds, manifest=manifest, progress=progress,
                 system={"name": "pendulum", "variant": variant, "params": params.to_dict()},
                 adopt_unrecorded=adopt_unrecorded)


def train_cli(args: object) -> tuple[int, list[dict]]:
    """``python -m rolnn train --system pendulum [--variant coupled]``: the committed run of the variant (settings
    PAPER_PENDULUM_SETTINGS for ``paper``, TrainSettings() for ``coupled``), ``--epochs`` replacing theirs.
    Returns the planned epochs and the log."""
    pendulum_params(args.variant)  # a clear error for an unknown variant
    base = PAPER_PENDULUM_SETTINGS if args.variant == "paper" else TrainSettings()
    s = TrainSettings(**{**base.to_dict(), "epochs": args.epochs if args.epochs is not None else base.epochs})
    max_seconds = None if args.max_minutes is None else 60 * args.max_minutes
    _, log = train_pendulum(args.out, s, variant=args.variant, resume=not args.fresh, max_seconds=max_seconds,
                            adopt_unrecorded=args.adopt_unrecorded)
    return s.epochs, log
