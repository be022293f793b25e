"""What a fresh clone builds once before the chapters run: the compiled (numba) kernels and the data sets the
chapters read. Each part is one task of ``tools/run_notebooks.py`` (the chapters that need it wait for it), so
that two chapters running side by side neither compile the same kernels twice nor wait, holding a worker, for
data another one is generating (measured on a fresh clone, 2 cores: chapters 02 and 07 compiled the fused
kernels at the same time, 88 s and 160 s of their run).

A part that is already built (the kernels in numba's cache next to their modules, the data in
``data/generated/``) costs a second or two.

The kernels compiled are the ones the build calls: at paper scale the chapters only evaluate committed models
(float64 rollouts and accelerations without gradients: chapters 02-07); chapter 07's training is published with
the code (``data/checkpoints/runs/``), so no paper-scale chapter trains and the training kernels (the adjoints
and the float32 stage-wise path) are left to whoever trains. A quick build trains (chapter 02's demo, chapter 07,
the puppet's tiny model) and compiles those too. On a fresh clone, the paper-scale book then compiles nothing the
warm-up did not (checked: numba's cache index before and after the chapters holds the same signatures).
"""

from __future__ import annotations

import time

import numpy as np
import torch

PARTS = {"fused_kernels": 72, "pendulum": 62, "puppet_data": 25, "stagewise_kernels": 12}
"""The parts and their seconds at paper scale on a fresh clone (one core, measured; a quick build's kernel parts
also compile the training kernels: ~150 s and ~75 s). The notebook runner starts the longest first."""


def _tiny_windows(n: int, m: int | None, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    q = 0.3 * torch.randn(3, 4, n, generator=g, dtype=dtype)
    qd = torch.randn(3, 4, n, generator=g, dtype=dtype)
    tau = torch.randn(3, 3, m or n, generator=g, dtype=dtype)
    return q, qd, tau


def _losses(fused: bool) -> None:
    """One loss and backward of a tiny model per dtype (and, stage-wise, with a learned actuation and both ways of
    holding the force): every compiled specialization the training and evaluation paths call."""
    from rolnn.core.model import ROLNN, ModelConfig

    for dtype in (torch.float32, torch.float64):
        for m in ((None,) if fused else (None, 3)):
            model = ROLNN.from_config(ModelConfig(dims=(15, 8, 3), n_inputs=m), dtype=dtype)
            q, qd, tau = _tiny_windows(15, m, dtype)
            for hold in ("force", "latent"):
                model.zero_grad()
                terms = model.loss(q, qd, tau, 1e-3, 1e-5, hold=hold, fused=fused if m is None else None)
                terms.total.backward()
                with torch.no_grad():
                    model.rollout(q[:, 0, :3], qd[:, 0, :3], tau, 1e-3, hold=hold, fused=fused and m is None)


def _rollouts(fused: bool) -> None:
    """The evaluation paths of the paper-scale chapters: float64 rollouts without gradients of a tiny model, by the
    fused kernels (no learned actuation: the pendulum, the toy) or stage-wise (with one: the puppet; chapter
    00b's accelerations), both ways of holding the force."""
    from rolnn.core.model import ROLNN, ModelConfig

    m = None if fused else 3
    model = ROLNN.from_config(ModelConfig(dims=(15, 8, 3), n_inputs=m), dtype=torch.float64)
    q, qd, tau = _tiny_windows(15, m, torch.float64)
    with torch.no_grad():
        for hold in ("force", "latent"):
            model.rollout(q[:, 0, :3], qd[:, 0, :3], tau, 1e-3, hold=hold, fused=fused)


def _ik() -> None:
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.tasks import circle, ik_posture, task_space_to_joints

    system = AugmentedPendulum()
    x, xd, xdd = circle(np.arange(5) * 1e-3, np.array([0.6, -0.4]), 0.3, 1.0)
    task_space_to_joints(system, x, xd, xdd, ik_posture(system, x[0], n_starts=2), posture_gain=1.0)


def _pendulum_data(quick: bool) -> None:
    from rolnn.systems.pendulum.config import PENDULUM_VARIANTS, TRAIN_SET, pendulum_params, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset

    scale = pendulum_scale(quick)
    params = pendulum_params("paper")
    for settings in (TRAIN_SET, scale.train_set, scale.test_set):  # the cache makes a repeated one free
        generate_dataset(settings, params, progress=False)
    if "coupled" in PENDULUM_VARIANTS:  # chapter 02's stress-test histogram reads the coupled test set
        generate_dataset(scale.test_set, pendulum_params("coupled"), progress=False)


def _puppet_data(quick: bool) -> None:
    from rolnn.paths import read_results
    from rolnn.systems.puppet import ablations
    from rolnn.systems.puppet.data import generate_puppet_dataset

    generate_puppet_dataset(progress=False)
    try:  # the adopted ablation's data, which chapter 06 regulates with (its own recording)
        adopted = read_results("puppet_ablations").get("adopted")
    except (OSError, ValueError):
        adopted = None
    if adopted in ablations.ABLATIONS and adopted != "baseline":
        ablations.data_for(ablations.ABLATIONS[adopted])


def build(part: str, quick: bool = False) -> float:
    """Build one of :data:`PARTS` (``quick``: the data sets and the training kernels of the quick build); returns
    the seconds it took."""
    t0 = time.perf_counter()
    if part in ("fused_kernels", "stagewise_kernels"):
        fused = part == "fused_kernels"
        if quick:  # a quick build trains: the losses, their adjoints, both dtypes
            _losses(fused)
        else:
            _rollouts(fused)
    elif part == "pendulum":  # the tracking circles' IK kernels and the data sets
        _ik()
        _pendulum_data(quick)
    elif part == "puppet_data":
        _puppet_data(quick)
    else:
        raise ValueError(f"unknown warm-up part {part!r}; choose from {', '.join(PARTS)}")
    return time.perf_counter() - t0
