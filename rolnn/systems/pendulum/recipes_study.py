"""The set-ups of the recipe study (issue 30): the recipe and its changes, the budget in training minutes and the
epochs it buys per change, the seeds, the tasks, and the adoption rule fixed before the results
(:func:`adopted_change`).
"""

from __future__ import annotations

from pathlib import Path

from rolnn.systems.pendulum.sweep_tasks import SweepTask

RECIPE = {"batch_size": 128, "amsgrad": True}
"""The recipe: that of the committed `paper` run (training.PAPER_PENDULUM_SETTINGS), the paper's learning rates
(AE 1.5e-2, LNN 7e-4), H = 10, 4000 windows, w = 1e-5."""


STUDY: dict[str, tuple[dict, str]] = {
    "recipe": ({}, "the paper run's recipe as committed (batch 128, AMSGrad, LNN rate 7e-4, AE rate 1.5e-2, w 1e-5)"),
    "w0": ({"weight_decay": 0.0}, "no weight decay on the LNN (w = 0 in eq. loss_RO_LNN)"),
    "lnn_lr_x3": ({"lr_lnn": 2.1e-3}, "the LNN learning rate x3 (2.1e-3)"),
    "lnn_lr_x10": ({"lr_lnn": 7e-3}, "the LNN learning rate x10 (7e-3)"),
    "batch_32": ({"batch_size": 32}, "batch 32 alone (4x the optimiser steps per epoch)"),
    "ae_lr_5e-2": ({"lr_ae": 5e-2}, "the AE learning rate 5e-2 alone (the authors' public code)"),
    "two_stage": ({"horizon": 50, "freeze_ae": True},
                  "two stages: the recipe for half the time (fibres and LNN), then the AE frozen and the LNN alone "
                  "on windows of H = 50 steps for the other half"),
}
"""The changes of the study over :data:`RECIPE`: name -> (settings, what it is). ``two_stage``'s settings are those
of its second stage."""


BUDGET_MINUTES = 6.0
"""The training time of every task [min of one core, at the calibrated :data:`SECONDS_PER_EPOCH`]. The issue that
asked for the study suggests 40; the first study ran at 6 (21 tasks took 104 min on two workers, scoring included);
``--minutes`` continues the same tasks longer."""


SECONDS_PER_EPOCH = {(128, 10): 1.57, (32, 10): 2.96, (128, 50): 5.91}
"""Seconds per epoch of one single-threaded training with a second one beside it on the other core, (batch,
horizon) -> s, measured on the study's machine (2-core AMD EPYC, fused path, 4000 windows; December 18, 2026): the
conversion of :data:`BUDGET_MINUTES` into epochs. The learning rates and the weight decay do not change it. Inside
the study's Dask workers the same epochs took longer (medians 1.91, 3.52 and 8.86 s, with other work on the machine
at times): the budget is equal in epochs at these calibrated times, and each task's measured time is reported."""


SEEDS = (0, 1, 2)


CONTROL_TRIALS = 6
"""Validation control problems per task and task kind (regulation, tracking): control_headline costs about 30 s of
one core per problem (190 s for 10, December 2026)."""


def study_epochs(change: str, minutes: float = BUDGET_MINUTES) -> int:
    """The epochs of ``change`` in ``minutes`` of one core (a multiple of 4 for the recipe: its snapshots at the
    quarters; for ``two_stage``: the epochs of its second stage, in half the time)."""
    if change not in STUDY:
        raise ValueError(f"unknown change {change!r}; the study has {sorted(STUDY)}")
    if not minutes > 0:
        raise ValueError(f"minutes must be > 0, got {minutes}")
    s = {**RECIPE, **STUDY[change][0]}
    seconds = 60.0 * minutes * (0.5 if change == "two_stage" else 1.0)
    spe = SECONDS_PER_EPOCH[(s["batch_size"], s.get("horizon", 10))]
    n = max(4, round(seconds / spe))
    return n if change == "two_stage" else 4 * max(1, round(n / 4))


def first_stage_epoch(minutes: float = BUDGET_MINUTES) -> int:
    """The recipe's snapshot that ``two_stage`` continues from: half of the recipe's epochs."""
    return study_epochs("recipe", minutes) // 2


def _relative(path: Path) -> str:
    from rolnn.paths import project_root

    try:
        return str(path.resolve().relative_to(project_root().resolve()))
    except ValueError:
        return str(path.resolve())


def study_tasks(root: Path, changes: tuple[str, ...] = tuple(STUDY), seeds: tuple[int, ...] = SEEDS,
                minutes: float = BUDGET_MINUTES, quick: bool = False) -> tuple[list[SweepTask], dict[str, str]]:
    """The tasks of the study (``<change>_s<seed>``, coupling 0, validation scoring) and the ``after`` map of
    :func:`run_sweep` (``two_stage`` waits for the recipe task of its seed, which is added if missing)."""
    if "two_stage" in changes and "recipe" not in changes:
        changes = ("recipe", *changes)
    tasks, after = [], {}
    for change in [c for c in STUDY if c in changes and c != "two_stage"] + (["two_stage"] * ("two_stage" in changes)):
        n = study_epochs(change, minutes)
        # the quarters, and every 250 epochs (the windows of the convergence rule) on a long budget
        quarters = tuple(sorted({0, n // 4, n // 2, 3 * n // 4, n, *range(0, n + 1, 250)}))
        for seed in seeds:
            name = f"{change}_s{seed}"
            settings = {**RECIPE, **STUDY[change][0], "epochs": n, "snapshots": quarters}
            init = ""
            if change == "two_stage":
                init = _relative(Path(root) / f"recipe_s{seed}" / f"epoch_{first_stage_epoch(minutes):04d}.pt")
                after[name] = f"recipe_s{seed}"
            tasks.append(SweepTask(name, coupling=0.0, seed=seed, settings=settings, init=init, quick_data=quick,
                                   n_angle_samples=500, n_control_trials=0, split="validation"))
    return tasks, after


PREDICTION_HORIZONS = ("0.1", "0.5", "1")
"""The open-loop prediction horizons [s] of a task's result (``final_prediction_joint_angles_rad``)."""


ADOPTION_RULE = {"angle_margin_deg": 1.0}
"""How the study picks the recipe to adopt (validation only): among the changes that beat the recipe on every
seed (their worst seed's gravity-acceleration error M^-1 g below the recipe's best seed's: a separation the seed
spread cannot explain) and whose median residual angle is at most ``angle_margin_deg`` above the recipe's, the one
with the lowest median error; the recipe itself where no change qualifies."""


def adopted_change(rows: dict[str, dict]) -> str:
    """:data:`ADOPTION_RULE` applied to :func:`~rolnn.systems.pendulum.recipes_report.study_rows`."""
    if "recipe" not in rows:
        raise ValueError("the study has no finished recipe task to compare the changes with")
    base = rows["recipe"]["metrics"]
    limit = base["angle_deg"]["median"] + ADOPTION_RULE["angle_margin_deg"]
    fits = [c for c, r in rows.items() if c != "recipe" and r["metrics"]["angle_deg"]["median"] <= limit
            and r["metrics"]["gravity_acceleration_error"]["max"] < base["gravity_acceleration_error"]["min"]]
    return min(fits, key=lambda c: rows[c]["metrics"]["gravity_acceleration_error"]["median"], default="recipe")


LONG_EPOCH = 750
"""The epoch of the longer comparison (:func:`~rolnn.systems.pendulum.recipes_long.score_run_at`): 19.6 min of one core
at the calibrated
:data:`SECONDS_PER_EPOCH` (batch 128, H = 10), 3.3x the study's budget, on three seeds of each set-up (a snapshot of
every run is kept every 250 epochs, so ``--epoch 1000`` compares the same runs later, once they have trained there;
the committed `paper` run's gravity-acceleration error starts to fall between 500 and 1000 epochs)."""


LONG_CHANGES = ("recipe", "lnn_lr_x10", "ae_lr_5e-2")
"""The set-ups of the longer comparison: the recipe and the two changes that moved the 6-min study most
(``lnn_lr_x10``: the lowest median gravity error; ``ae_lr_5e-2``: the residual angle 13 deg against the recipe's
31), all at the recipe's time per epoch, so equal epochs are equal training time."""


def long_run(change: str, seed: int) -> str:
    """The run of data/checkpoints/ that holds set-up ``change`` and ``seed`` at :data:`LONG_EPOCH`: the committed
    `paper` run for the recipe's seed 0 (the recipe *is* its settings), else ``pendulum_<change>_s<seed>`` (trained
    on from the study's task by ``converge``)."""
    from rolnn.systems.pendulum.training import recipe_run

    if change not in STUDY or change == "two_stage":
        raise ValueError(f"unknown set-up {change!r} for the longer comparison; one of "
                         f"{', '.join(c for c in STUDY if c != 'two_stage')}")
    return "pendulum" if change == "recipe" and seed == 0 else recipe_run(change, seed)


def long_adopted(long: dict, rows: dict[str, dict]) -> str:
    """:func:`adopted_change` on the longer comparison, where a set-up with a seed that diverged or failed to be
    scored cannot be adopted (the rule needs every seed to beat the recipe)."""
    bad = {n.rsplit("_s", 1)[0] for n in long.get("failures", {})}
    return adopted_change({c: r for c, r in rows.items() if c == "recipe" or c not in bad})


