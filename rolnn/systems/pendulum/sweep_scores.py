"""The scores of a sweep task (DESIGN section 9): the residual angle of its model and snapshots on held-out states
(:func:`score_models`), the headline control numbers of chapters 03 and 04 (:func:`run_control`), and the exact
residual angle of the Euclidean-orthogonal projection against the coupling (:func:`exact_angles`, no training).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from rolnn.runner import single_threaded
from rolnn.systems.pendulum.sweep_tasks import (
    COUPLINGS,
    SweepTask,
)


def _stats_deg(rad: np.ndarray) -> dict[str, float]:
    deg = np.degrees(np.asarray(rad, dtype=float))
    return {"median": float(np.median(deg)), "q25": float(np.percentile(deg, 25)),
            "q75": float(np.percentile(deg, 75))}


def score_models(final: Path, snapshots: list[Path], manifest: Path, params: object, held: object,
                 n_angle_samples: int, seed: int) -> dict:
    """The validation or test scores of one trained model ``final`` and its ``snapshots`` (``epoch_NNNN.pt``
    files, verified by ``manifest``) on the held-out data set ``held`` (DataSettings) of the pendulum ``params``:
    the learned residual angle 90 deg - alpha at ``n_angle_samples`` states (median etc., per snapshot too), the
    exact one of the Euclidean-orthogonal projection, the latent dynamics checks per snapshot
    (``rolnn.evaluation.dynamics_summary`` at 200 of the states), the open-loop joint-angle prediction at 0.1 / 0.5
    / 1 s and the reconstruction error. The scorer of every sweep task and of the recipe study's longer
    comparison (``recipes_long.score_run_at``)."""
    import torch

    from rolnn.core.model import ROLNN
    from rolnn.core.training import DT
    from rolnn.evaluation import (
        dynamics_summary,
        prediction_check,
        reconstruction_rmse,
        riemannian_angles,
    )
    from rolnn.systems.pendulum.analysis import ideal_projection_residual_angles
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

    system = AugmentedPendulum(params)
    model64 = ROLNN.load(final, manifest=manifest, dtype=torch.float64)
    test = generate_dataset(held, params, progress=False, workers=1)
    q, qd = test.q.reshape(-1, system.n), test.qd.reshape(-1, system.n)
    pick = np.random.default_rng(seed).choice(q.shape[0], size=min(n_angle_samples, q.shape[0]), replace=False)
    learned = np.pi / 2 - riemannian_angles(model64, system, q[pick], qd[pick])
    exact = ideal_projection_residual_angles(system, q[pick], qd[pick])
    by_epoch = {}  # the residual angle of every snapshot: whether the angle has plateaued at the end of the run
    dynamics = {}  # and the latent dynamics against the true system pulled back (rolnn.evaluation.dynamics)
    tau = test.tau.reshape(-1, system.n)
    dyn_pick = pick[:200]
    for snap in sorted(snapshots):
        m = ROLNN.load(snap, manifest=manifest, dtype=torch.float64)
        epoch = str(int(snap.stem.split("_")[1]))
        by_epoch[epoch] = _stats_deg(np.pi / 2 - riemannian_angles(m, system, q[pick], qd[pick]))
        dynamics[epoch] = dynamics_summary(m, system, q[dyn_pick], qd[dyn_pick], tau[dyn_pick])
    horizons = tuple(h for h in (0.1, 0.5, 1.0) if round(h / DT) < test.q.shape[1])
    prediction = prediction_check(model64, test.q, test.qd, test.tau, DT, horizons, n_starts=20, seed=seed,
                                  coordinates=lambda x: system.h_inv(x)[..., :3])
    rec_q, rec_qd = reconstruction_rmse(model64, test.q, test.qd)
    return {"learned_residual_deg": _stats_deg(learned), "learned_residual_deg_by_epoch": by_epoch,
            "dynamics_by_epoch": dynamics, "final_prediction_joint_angles_rad": prediction,
            "euclidean_residual_deg": _stats_deg(exact), "test_reconstruction_rmse": {"q": rec_q, "qd": rec_qd}}


def evaluate_task(task: SweepTask, root: str | Path, params: object, ds: object, s: object, log: list[dict],
                  t0: float) -> dict:
    """The result of a trained task (written to ``result.json``): :func:`score_models` of its final model and
    snapshots on test (or validation) states, loss, regulation, epochs, time."""
    import torch

    from rolnn.core.model import ROLNN
    from rolnn.systems.pendulum.config import pendulum_scale
    from rolnn.systems.pendulum.experiments import regulation_consequence
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    out = Path(root) / task.name
    if log[-1]["epoch"] < s.epochs:
        raise RuntimeError(f"task {task.name} stopped at epoch {log[-1]['epoch']} of {s.epochs}")
    scale = pendulum_scale(task.quick_data)
    held = scale.validation_set if task.split == "validation" else scale.test_set
    scores = score_models(out / "final.pt", list(out.glob("epoch_*.pt")), out / "MANIFEST.json", params, held,
                          task.n_angle_samples, task.seed)
    losses = [float(e["total"]) for e in log]
    result = {"task": asdict(task), "task_key": task.key(), "epochs": int(log[-1]["epoch"]), "split": task.split,
              "final_loss": losses[-1], "learned_residual_deg": scores["learned_residual_deg"],
              "learned_residual_deg_by_epoch": scores["learned_residual_deg_by_epoch"], "loss_by_epoch": losses,
              **{k: scores[k] for k in ("dynamics_by_epoch", "final_prediction_joint_angles_rad",
                                        "euclidean_residual_deg", "test_reconstruction_rmse")},
              "seconds": time.perf_counter() - t0,
              "training_seconds": float(sum(e["seconds"] for e in log)),
              "trained_with": max(int(e.get("ensemble", 1)) for e in log)}
    if task.n_control_trials > 0:
        model64 = ROLNN.load(out / "final.pt", manifest=out / "MANIFEST.json", dtype=torch.float64)
        setup = PendulumSetup.of(AugmentedPendulum(params), model64, pendulum_scale(task.quick_data), train=ds)
        result["regulation"] = regulation_consequence(setup, n_trials=task.n_control_trials, seed=task.seed,
                                                      duration=1.0 if task.quick_data else 5.0)
    result_path = out / "result.json"
    tmp = result_path.with_name("result.json.tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, result_path)
    return {**result, "skipped": False}


def run_control(task: SweepTask, root: str | Path, n_trials: int = 10, seed: int = 0) -> dict:
    """The headline control numbers (experiments.control_headline: regulation and tracking, RO-LNN / PD with
    the paper's and the designed gains, on the chapters' test problems ``seed``) of a finished task's final
    model, written to ``root / task.name / control.json``; reused while the model file and the settings match.
    Only for couplings that are a named variant (0: paper, 0.4: coupled), whose training sets the tracking
    references are drawn inside."""
    single_threaded()
    import torch

    from rolnn.core.checkpoints import sha256_file
    from rolnn.core.model import ROLNN
    from rolnn.systems.pendulum.config import PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.experiments import control_headline
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    torch.set_num_threads(1)
    out = Path(root) / task.name
    params = PendulumParams(coupling=task.coupling)
    if params.variant == "custom":
        raise ValueError(f"task {task.name}: coupling {task.coupling} is not a named pendulum variant; the control "
                         "headline needs its references drawn in a variant's training data (couplings 0 and 0.4)")
    final = out / "final.pt"
    if not final.is_file():
        raise FileNotFoundError(f"task {task.name} has no final model {final}; train it first (python -m rolnn sweep "
                                "coupling ...)")
    key = hashlib.sha256(json.dumps({"model": sha256_file(final), "n_trials": n_trials, "seed": seed,
                                     "quick": task.quick_data}).encode()).hexdigest()
    path = out / "control.json"
    if path.is_file():
        try:
            done = json.loads(path.read_text())
            if done.get("control_key") == key:
                return {**done, "skipped": True}
        except ValueError:
            pass
    t0 = time.perf_counter()
    model = ROLNN.load(final, manifest=out / "MANIFEST.json", dtype=torch.float64)
    ds = generate_dataset(pendulum_scale(task.quick_data).train_set, params, progress=False, workers=1)
    res = {"control_key": key, "task": task.name, "epochs": json.loads(final.with_suffix(".json").read_text())["epoch"],
           **control_headline(PendulumSetup.of(AugmentedPendulum(params), model, pendulum_scale(task.quick_data),
                                               train=ds), n_trials=n_trials, seed=seed)}
    res["seconds"] = time.perf_counter() - t0
    tmp = path.with_name("control.json.tmp")
    tmp.write_text(json.dumps(res, indent=2))
    os.replace(tmp, path)
    return {**res, "skipped": False}


def exact_angles(couplings: tuple[float, ...] = COUPLINGS, quick: bool = False, n_samples: int = 1000,
                 seed: int = 0) -> dict:
    """The no-training part of the sweep: median and quartiles of the exact residual angle of the
    Euclidean-orthogonal projection onto the ideal manifold, over test states, for each coupling."""
    from rolnn.systems.pendulum.analysis import ideal_projection_residual_angles
    from rolnn.systems.pendulum.config import PendulumParams, pendulum_scale
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum

    out = {}
    for c in couplings:
        params = PendulumParams(coupling=c)
        system = AugmentedPendulum(params)
        test = generate_dataset(pendulum_scale(quick).test_set, params, progress=False)
        q, qd = test.q.reshape(-1, system.n), test.qd.reshape(-1, system.n)
        pick = np.random.default_rng(seed).choice(q.shape[0], size=min(n_samples, q.shape[0]), replace=False)
        out[str(c)] = _stats_deg(ideal_projection_residual_angles(system, q[pick], qd[pick]))
    return {"quick": quick, "n_samples": n_samples, "euclidean_residual_deg_by_coupling": out}


