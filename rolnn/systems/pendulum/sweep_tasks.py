"""The tasks of the sweeps (DESIGN section 9): the coupling values, the recipe and its named changes, one resumable
training task (:class:`SweepTask`), its settings, data and finished result, and the grouping of tasks that share an
optimiser step (:func:`group_tasks`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

COUPLINGS = (0.0, 0.05, 0.1, 0.2, 0.4)
"""The coupling values of the sweep (the amplitude of the pendulum in the observed mesh coordinates)."""


RECIPE = {"batch_size": 128, "amsgrad": True}
"""The recipe of every sweep task, that of the paper run (training.PAPER_PENDULUM_SETTINGS), over a shorter budget."""


CHANGES: dict[str, tuple[dict, str]] = {
    "more_steps": ({"batch_size": 32, "lr_ae": 5e-2},
                   "4x the optimiser steps per epoch (batch 32) and the authors' AE learning rate 5e-2"),
    "lnn_x10": ({"lnn_weight": 10.0}, "the two LNN terms of eq. loss_RO_LNN weighted 10x against l_AE"),
    "horizon_50": ({"horizon": 50}, "windows of H = 50 steps (5x the paper's), over 1/5 of the epochs: equal compute"),
    "accel": ({"accel_weight": 1e-3},
              "an acceleration-level term (ROLNN.acceleration_loss): the LNN's latent acceleration under d phi^T tau "
              "against the measured d rho qdd + d2rho[qd, qd], weight 1e-3 (on the trained paper model the term "
              "is then as large as the whole eq. loss_RO_LNN)"),
    "accel_x10": ({"accel_weight": 1e-2},
                  "the acceleration-level term of `accel` with 10x its weight (1e-2): it dominates the loss"),
}
"""Training changes that might carry the M signal into the fibres (DESIGN section 9): name -> (settings over the
recipe, what it is). Each runs at the sweep's budget in epochs, except where its note says otherwise."""


def sweep_tasks(couplings: tuple[float, ...], seeds: tuple[int, ...], epochs: int, snapshot_every: int,
                change: str | None = None, init: str = "") -> list[SweepTask]:
    """The tasks of the coupling sweep (``change=None``: the recipe) or of a training change, one per coupling and
    seed; horizon_50 trains epochs // 5 epochs (its windows cost 5x). ``init`` (a committed model): fine-tunes
    from it, named ``ft_...``."""
    extra = {} if change is None else CHANGES[change][0]
    n_epochs = max(1, epochs // 5) if change == "horizon_50" else epochs
    every = max(1, snapshot_every // 5) if change == "horizon_50" else snapshot_every
    prefix = ("ft_" if init else "") + ("" if change is None else f"{change}_")
    return [SweepTask(f"{prefix}c{c:g}_s{s}", coupling=c, seed=s, init=init,
                      settings={**RECIPE, **extra, "epochs": n_epochs,
                                "snapshots": tuple(range(0, n_epochs + 1, every))})
            for c in couplings for s in seeds]


@dataclass(frozen=True)
class SweepTask:
    """One training of a sweep: the pendulum with ``coupling``, a seed, and overrides of the training settings and
    model config (``TrainSettings`` / ``ModelConfig`` field names); ``quick_data`` uses the small data sets."""

    name: str
    coupling: float = 0.0
    seed: int = 0
    settings: dict = field(default_factory=dict)
    model: dict = field(default_factory=dict)
    quick_data: bool = False
    n_angle_samples: int = 1000
    n_control_trials: int = 10
    init: str = ""
    """A committed model (path from the project root, or absolute; verified by its manifest) the training starts
    from instead of a fresh initialisation: a fine-tune with the task's settings (its model config is the init's)."""
    split: str = "test"
    """The held-out states the result is scored on: "test" (the chapters' test set) or "validation"
    (config.VALIDATION_SET, where recipes are chosen)."""

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise ValueError(f"task name {self.name!r} must be a plain folder name")
        if self.split not in ("test", "validation"):
            raise ValueError(f"task {self.name}: split must be 'test' or 'validation', got {self.split!r}")

    def key(self) -> str:
        """sha256 of the task's definition: a result is reused only for the same task (``split`` enters only where
        it is not the default, so that the results of tasks defined before it existed stay valid)."""
        d = asdict(self)
        if d["split"] == "test":
            del d["split"]
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()


def settings_of(task: SweepTask) -> object:
    """The task's TrainSettings: the defaults, its seed, then its settings (the recipe and its change)."""
    from rolnn.core.training import TrainSettings

    return TrainSettings(**{**TrainSettings().to_dict(), "seed": task.seed, **task.settings})


def finished_result(task: SweepTask, root: str | Path) -> dict | None:
    """The task's result if ``root / task.name / result.json`` holds one for this very task, else None."""
    result_path = Path(root) / task.name / "result.json"
    if result_path.is_file():
        try:
            done = json.loads(result_path.read_text())
            if done.get("task_key") == task.key():
                return {**done, "skipped": True}
        except ValueError:
            pass  # an unreadable result is recomputed
    return None


def prepare_task(task: SweepTask, root: str | Path) -> tuple:
    """The data, settings, model config and training run (a RunSpec) of one task."""
    from rolnn.core.model import ROLNN, ModelConfig
    from rolnn.core.training import RunSpec, make_windows
    from rolnn.systems.pendulum.config import PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset

    out = Path(root) / task.name
    params = PendulumParams(coupling=task.coupling)
    ds = generate_dataset(pendulum_scale(task.quick_data).train_set, params, progress=False, workers=1)
    s = settings_of(task)
    init = None
    if task.init:
        from rolnn.paths import project_root

        init_path = Path(task.init) if Path(task.init).is_absolute() else project_root() / task.init
        init = ROLNN.load(init_path)
        cfg = init.config
    else:
        cfg = ModelConfig(**{**ModelConfig().to_dict(), "seed": task.seed, **task.model})
    windows = make_windows(ds, s.n_windows, s.horizon, s.seed)
    spec = RunSpec(windows, out, s, cfg, manifest=out / "MANIFEST.json",
                   system={"name": "pendulum", "variant": params.variant, "params": params.to_dict()},
                   init=init, init_record=task.init or None)
    return params, ds, s, spec


def ensemble_key(task: SweepTask) -> str:
    """Tasks with the same key can train in one ensemble: the settings the runs of an ensemble share
    (rolnn.core.training: windows count and horizon, batch, step, hold), the architecture and the data scale. Tasks
    with the acceleration term (evaluated per run) are kept alone."""
    from rolnn.core.model import ModelConfig

    s = settings_of(task)
    if s.accel_weight > 0.0:
        return f"alone:{task.name}"
    cfg = ModelConfig(**{**ModelConfig().to_dict(), **task.model}).to_dict()
    arch = task.init or [cfg[k] for k in ("dims", "hidden", "activation_t", "n_inputs", "actuation_hidden")]
    shared = (s.n_windows, s.horizon, s.batch_size, s.dt, s.hold, task.quick_data, arch)
    return hashlib.sha256(json.dumps(shared, default=str).encode()).hexdigest()


ENSEMBLE_MAX = 4
"""The largest ensemble :func:`~rolnn.systems.pendulum.sweep.run_sweep` forms by default: measured per-model throughput
on one thread (make bench,
December 18, 2026) 1.0 / 1.04 / 1.09 / 1.09x at K = 1 / 2 / 4 / 8 for batch 128, 1.0 / 1.09 / 1.12 / 1.19x for batch
32: beyond 4 the gain is small and a failure of the group's process costs more runs."""


def group_tasks(tasks: list[SweepTask], ensemble: int) -> list[list[SweepTask]]:
    """Tasks in groups of at most ``ensemble`` that share an :func:`ensemble_key`, in the order given (each group
    as balanced as the count allows)."""
    if ensemble < 1:
        raise ValueError(f"ensemble must be >= 1, got {ensemble}")
    by_key: dict[str, list[SweepTask]] = {}
    for t in tasks:
        by_key.setdefault(ensemble_key(t), []).append(t)
    groups = []
    for same in by_key.values():
        n_groups = -(-len(same) // ensemble)
        groups += [same[i::n_groups] for i in range(n_groups)]
    return groups


def name_parts(name: str) -> tuple[bool, str | None]:
    """(fine-tune?, change or None) of a task name ``[ft_][change_]c{coupling}_s{seed}``; the longest change
    name that fits wins (``accel_x10_c0_s0`` is of ``accel_x10``, not ``accel``)."""
    fine_tune = name.startswith("ft_")
    bare = name[3:] if fine_tune else name
    fits = [k for k in CHANGES if bare.startswith(f"{k}_c")]
    return fine_tune, max(fits, key=len) if fits else None


