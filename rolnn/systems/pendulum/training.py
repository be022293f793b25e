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


def recipe_settings(change: str, seed: int = 0, epochs: int | None = None) -> TrainSettings:
    """The `paper` run's settings (PAPER_PENDULUM_SETTINGS) with a change of the recipe study
    (``recipes_study.STUDY``: its settings over the recipe), another ``seed`` (windows and initialisation) and
    ``epochs`` (default the paper run's), with snapshots at 0, 10, 100 and every 250 epochs (the windows of the
    convergence rule). ``two_stage`` is two runs, not one: refused."""
    from rolnn.systems.pendulum.recipes_study import STUDY

    if change not in STUDY:
        raise ValueError(f"unknown recipe {change!r}; the recipe study has {', '.join(STUDY)}")
    if change == "two_stage":
        raise ValueError("two_stage is a recipe run followed by a second run from its snapshot; train it with "
                         "python -m rolnn.systems.pendulum.recipes train --changes two_stage")
    n = epochs if epochs is not None else PAPER_PENDULUM_SETTINGS.epochs
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    snapshots = tuple(sorted({0, n, *(e for e in (10, 100) if e < n), *range(0, n + 1, 250)}))
    return TrainSettings(**{**PAPER_PENDULUM_SETTINGS.to_dict(), **STUDY[change][0], "seed": seed, "epochs": n,
                            "snapshots": snapshots})


def recipe_run(change: str, seed: int = 0) -> str:
    """The folder of data/checkpoints/ of a recipe-study run trained on (``pendulum_<change>_s<seed>``)."""
    return f"pendulum_{change}_s{seed}"


STUDY_COPIED = ("checkpoint.pt", "latest.pt", "latest.json", "final.pt", "final.json", "log.json")
"""The files of a recipe-study task that a run continuing it takes over (with its ``epoch_*`` snapshots); its
``result.json`` and ``control.json`` score the study's budget and stay with the study."""


def adopt_study_task(change: str, seed: int, study_root: Path | None = None, out_dir: Path | None = None) -> Path:
    """Continue a recipe-study task as a run of its own: copy its checkpoint, log and snapshots from
    ``study_root / <change>_s<seed>`` (default data/sweeps/recipes) into ``out_dir`` (default
    ``data/checkpoints/<recipe_run>``) and record them in the project manifest, once (an existing run is left as
    it is). The study task trained with :func:`recipe_settings`' settings, windows and model config, so the run
    resumes it exactly. Returns the run folder."""
    import shutil

    from rolnn.core.checkpoints import record_in_manifest, verify_checkpoint
    from rolnn.paths import project_root

    src = (study_root or project_root() / "data" / "sweeps" / "recipes") / f"{change}_s{seed}"
    out = out_dir or checkpoint_dir() / recipe_run(change, seed)
    if (out / "checkpoint.pt").is_file():
        return out
    if not (src / "checkpoint.pt").is_file():
        raise FileNotFoundError(f"no recipe-study task {src} to continue; train it first (python -m "
                                f"rolnn.systems.pendulum.recipes train --changes {change} --seeds {seed}) or train "
                                "the run from scratch with --fresh")
    names = [n for n in STUDY_COPIED if (src / n).is_file()] + sorted(p.name for p in src.glob("epoch_*.*"))
    for name in names:  # the study's own manifest vouches for what is copied
        if name.endswith((".pt", ".json")) and name != "log.json":
            verify_checkpoint(src / name, src / "MANIFEST.json")
    out.mkdir(parents=True, exist_ok=True)
    manifest = out.parent / "MANIFEST.json"
    for name in names:
        shutil.copy2(src / name, out / name)
        record_in_manifest(out / name, manifest)
    return out


def train_cli(args: object) -> tuple[int, list[dict]]:
    """``python -m rolnn train --system pendulum [--variant coupled]``: the committed run of the variant (settings
    PAPER_PENDULUM_SETTINGS for ``paper``, TrainSettings() for ``coupled``), ``--epochs`` replacing theirs.
    ``--recipe <change> [--seed S]``: the `paper` variant with a change of the recipe study
    (:func:`recipe_settings`) into ``data/checkpoints/<recipe_run>``, continuing the study's task of that change
    and seed where the run does not exist yet (:func:`adopt_study_task`). Returns the planned epochs and the log."""
    pendulum_params(args.variant)  # a clear error for an unknown variant
    recipe, seed = getattr(args, "recipe", None), getattr(args, "seed", None)
    max_seconds = None if args.max_minutes is None else 60 * args.max_minutes
    if recipe is not None:
        if args.variant != "paper":
            raise ValueError("--recipe trains the paper variant (the recipe study's)")
        s = recipe_settings(recipe, seed or 0, args.epochs)
        out = args.out or checkpoint_dir() / recipe_run(recipe, seed or 0)
        if not args.fresh:
            adopt_study_task(recipe, seed or 0, out_dir=out)
        _, log = train_pendulum(out, s, variant="paper", resume=not args.fresh, max_seconds=max_seconds,
                                adopt_unrecorded=args.adopt_unrecorded)
        return s.epochs, log
    if seed is not None:
        raise ValueError("--seed goes with --recipe (the committed runs have their own seeds)")
    base = PAPER_PENDULUM_SETTINGS if args.variant == "paper" else TrainSettings()
    s = TrainSettings(**{**base.to_dict(), "epochs": args.epochs if args.epochs is not None else base.epochs})
    _, log = train_pendulum(args.out, s, variant=args.variant, resume=not args.fresh, max_seconds=max_seconds,
                            adopt_unrecorded=args.adopt_unrecorded)
    return s.epochs, log
