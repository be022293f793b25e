"""The adopted ablation (issue: the puppet ablations): its long run past the budget (to the committed baseline's
4800 epochs), its model and log, the step-response scan along its training (stored with it) and the chapter's
regulation procedure for it on the test references. The adoption itself, on validation data only, is
:func:`rolnn.systems.puppet.ablations.adopt`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from rolnn.core.checkpoints import (
    available_snapshots,
    best_snapshot,
    checkpoint_dir,
    record_in_manifest,
    verify_checkpoint,
)
from rolnn.core.model import ROLNN, load_pretrained
from rolnn.systems.puppet.ablations import ABLATIONS, Ablation, _train, default_root, divergence_record
from rolnn.systems.puppet.checks import snapshot_row
from rolnn.systems.puppet.choices import stored_gain_scale, stored_snapshot_scan
from rolnn.systems.puppet.config import PuppetRegulationSettings
from rolnn.systems.puppet.data import generate_puppet_dataset
from rolnn.systems.puppet.experiments import (
    at_grid_edge,
    latent_gains,
    reachable_references,
    regulation_summary,
    run_puppet_regulation,
)
from rolnn.systems.puppet.scene import Puppet

CONVERGED_EPOCHS = 4800
"""The epochs of the adopted ablation's long run: the committed baseline's (PUPPET_SETTINGS.epochs)."""


def run_name(ab: Ablation) -> str:
    """The committed run of an adopted ablation trained on: ``data/checkpoints/puppet_<name>/``."""
    return f"puppet_{ab.name}"


def continue_adopted(ab: Ablation, epochs: int = CONVERGED_EPOCHS, root: str | Path | None = None,
                     out_root: str | Path | None = None, max_seconds: float | None = None, progress: bool = False
                     ) -> tuple[ROLNN, list[dict]]:
    """Train an adopted ablation on past its budget, to ``epochs``: the first call copies its budget run
    (``root/<name>/checkpoint.pt`` and ``log.json``, verified against ``root/MANIFEST.json``) into
    ``out_root/puppet_<name>/`` (default ``data/checkpoints/``, manifest ``out_root/MANIFEST.json``), then the run
    resumes there, resumably, with only the epochs and the snapshots changed (a resume allows them): the same
    run as an uninterrupted one of ``epochs`` epochs, as no schedule depends on the planned epochs."""

    root = Path(root) if root is not None else default_root()
    out_root = Path(out_root) if out_root is not None else checkpoint_dir()
    src, out = root / ab.name, out_root / run_name(ab)
    diverged = long_run_divergence(ab, out_root)
    if diverged is not None:  # the run is deterministic: a resume from the last good checkpoint repeats it
        raise FloatingPointError(
            f"the long run of {ab.name} diverged in training at epoch {diverged['epoch']} (last good checkpoint: "
            f"epoch {diverged['last_checkpoint']}, {out / 'diverged.json'}); a resume repeats it. It is reported as "
            f"diverged, not retried: training it on with other settings would be another set-up")
    if ab.n_epochs >= epochs:
        raise ValueError(f"ablation {ab.name} already trains {ab.n_epochs} epochs; continue to more than that")
    if not (out / "checkpoint.pt").is_file():
        for f in ("checkpoint.pt", "log.json"):
            if not (src / f).is_file():
                raise ValueError(f"{src / f} is missing: train the ablation to its budget first "
                                 f"(python -m rolnn.systems.puppet.ablations {ab.name})")
            verify_checkpoint(src / f, root / "MANIFEST.json")
        out.mkdir(parents=True, exist_ok=True)
        for f in ("checkpoint.pt", "log.json"):
            shutil.copy2(src / f, out / f)
            record_in_manifest(out / f, out_root / "MANIFEST.json")
    snapshots = sorted(e for e in {*ab.settings().snapshots, 2000, 3000, epochs} if e <= epochs)
    s = dataclasses.replace(ab.settings(), epochs=epochs, snapshots=tuple(snapshots))
    return _train(ab, s, out, out_root / "MANIFEST.json", max_seconds=max_seconds, progress=progress,
                  system={"continued_from": f"{root.name}/{ab.name} epoch {ab.n_epochs}"})


def long_run_divergence(ab: Ablation, out_root: str | Path | None = None) -> dict | None:
    """The record of the adopted ablation's long run (``out_root/puppet_<name>/``, default ``data/checkpoints/``)
    where its loss turned non-finite (``diverged.json`` of :func:`rolnn.core.training.train`): the epoch, the last
    good checkpoint (the run's ``latest``, so :func:`adopted_model` is the model of that epoch) and the losses;
    None where it has not diverged."""
    out_root = Path(out_root) if out_root is not None else checkpoint_dir()
    return divergence_record(out_root / run_name(ab))


def adopted_model(ab: Ablation, root: str | Path | None = None) -> tuple[ROLNN, int, str]:
    """The adopted ablation's model (float64), its epoch and where it comes from: the best snapshot of its long run
    ``data/checkpoints/puppet_<name>/`` (:func:`continue_adopted`) where one is committed, else its budget run's
    final model (``root/<name>/final.pt``)."""
    if ab == ABLATIONS["baseline"]:
        raise ValueError("the baseline is the chapter's own model (data/checkpoints/puppet), not an adopted run")
    if (checkpoint_dir() / run_name(ab)).is_dir() and available_snapshots(run_name(ab)):
        snap, epoch = best_snapshot(run_name(ab))
        return load_pretrained(run_name(ab), snap), epoch, f"data/checkpoints/{run_name(ab)}/{snap}.pt"
    root = Path(root) if root is not None else default_root()
    path = root / ab.name / "final.pt"
    if not path.is_file():
        raise ValueError(f"{path} is missing: train the ablation first (python -m rolnn.systems.puppet.ablations "
                         f"{ab.name})")
    return ROLNN.load(path, manifest=root / "MANIFEST.json"), ab.n_epochs, f"data/ablations/puppet/{ab.name}/final.pt"


def adopted_log(ab: Ablation, epoch: int, root: str | Path | None = None, out_root: str | Path | None = None
                ) -> tuple[list[dict], int]:
    """The training log of the adopted model up to ``epoch`` and the epochs its run plans: its long run's
    (``out_root/puppet_<name>/``, default ``data/checkpoints/``; it holds the budget run's epochs it continued)
    where committed, else its budget run's (``root/<name>/``)."""
    root = Path(root) if root is not None else default_root()
    out_root = Path(out_root) if out_root is not None else checkpoint_dir()
    long_log = out_root / run_name(ab) / "log.json"
    path = long_log if long_log.is_file() else root / ab.name / "log.json"
    if not path.is_file():
        raise ValueError(f"{path} is missing: train the ablation first (python -m rolnn.systems.puppet.ablations "
                         f"{ab.name})")
    log = json.loads(path.read_text())
    return [e for e in log["epochs"] if e["epoch"] <= epoch], int(log["meta"]["train_settings"]["epochs"])


def adopted_snapshot_scan(ab: Ablation, model: ROLNN, epoch: int, step_runs: dict, data: object,
                          root: str | Path | None = None, out_root: str | Path | None = None) -> list[dict]:
    """The step-response check along the adopted ablation's training, from epoch 0 to ``epoch`` (``model``, the
    adopted model at that epoch): the budget run's snapshots (``root/<name>/epoch_*.pt``) and its long run's
    (``out_root/puppet_<name>/epoch_*.pt``, default ``data/checkpoints/``), scored on the same simulated
    ``step_runs`` as :func:`~rolnn.systems.puppet.checks.snapshot_scan` does (rows of the same form, sorted
    by epoch; a snapshot whose rollout blows up is recorded as diverged). A diagnostic of how the learned input
    evolves, not a choice of the model (that is fixed by :func:`adopted_model`)."""
    found = _adopted_snapshots(ab, epoch, root, out_root)
    return ([snapshot_row(label, e, ROLNN.load(pt, manifest=manifest), step_runs, data)
             for e, (label, pt, manifest) in sorted(found.items())]
            + [snapshot_row("adopted", epoch, model, step_runs, data)])


def _adopted_snapshots(ab: Ablation, epoch: int, root: str | Path | None = None, out_root: str | Path | None = None
                       ) -> dict[int, tuple[str, Path, Path]]:
    """epoch -> (label, file, manifest) of the adopted ablation's snapshots before ``epoch``: its budget run's, then
    its long run's."""
    root = Path(root) if root is not None else default_root()
    out_root = Path(out_root) if out_root is not None else checkpoint_dir()
    found: dict[int, tuple[str, Path, Path]] = {}
    for folder, manifest, label in ((root / ab.name, root / "MANIFEST.json", "budget"),
                                    (out_root / run_name(ab), out_root / "MANIFEST.json", "long")):
        for pt in sorted(folder.glob("epoch_*.pt")):
            e = json.loads(pt.with_suffix(".json").read_text())["epoch"]
            if e < epoch:
                found[e] = (f"{label}/{pt.stem}", pt, manifest)
    return found


def stored_adopted_scan(ab: Ablation, model: ROLNN, epoch: int, step_runs: dict, data: object, puppet: Puppet,
                        settings: object) -> list[dict]:
    """:func:`adopted_snapshot_scan`, stored with the adopted model
    (:func:`rolnn.systems.puppet.choices.stored_snapshot_scan`)."""
    files = [pt for _, pt, _ in _adopted_snapshots(ab, epoch).values()]
    return stored_snapshot_scan(f"puppet_{ab.name}_snapshot_scan",
                                lambda: adopted_snapshot_scan(ab, model, epoch, step_runs, data),
                                puppet, model, settings, data, files)


def budget_choice(result: dict) -> tuple[float, dict]:
    """The gain scale k and the validation sweep :func:`~rolnn.systems.puppet.ablations.score` chose for an
    ablation's budget model (keys as floats, as :func:`~rolnn.systems.puppet.experiments.choose_gain_scale` returns
    them)."""
    g = result["regulation"]
    return float(g["kd_full"]), {float(k): v for k, v in g["sweep"].items()}


def regulate_adopted(ab: Ablation, model: ROLNN, settings: PuppetRegulationSettings, grid: tuple[float, ...],
                     baseline_summary: list[dict], chosen: tuple[float, dict] | None = None) -> dict:
    """The chapter's regulation procedure for the adopted ablation's ``model`` on the test references (those of
    ``settings.seed``, the same puppet motions as the baseline's; observed with the bar points where the ablation
    observes them, distances on the body only): k chosen on the validation references from ``grid`` (the default
    for an empty grid, the quick build; ``chosen``: a (k, sweep) already chosen for this model, e.g. by
    :func:`~rolnn.systems.puppet.ablations.score` for the budget model), the designed gains, the RO-LNN lift. The
    replays do not depend on the model: their rows are the baseline's (``baseline_summary``). Returns the puppet,
    targets, gains, sweep, :class:`~rolnn.systems.puppet.experiments.PuppetRegulation` and the merged summary."""
    puppet = Puppet(observe_bar=ab.observe_bar)
    q_train = generate_puppet_dataset(observe_bar=ab.observe_bar, progress=False).q_rec.reshape(-1, puppet.n)
    k, sweep = chosen if chosen is not None else stored_gain_scale(puppet, model, q_train, settings, grid)
    gains = latent_gains(model, q_train, k)
    targets = reachable_references(puppet, settings)
    result = run_puppet_regulation(puppet, model, targets, gains, settings, controllers=("rolnn",), progress=False)
    summary = regulation_summary(result)
    for own, base in zip(summary, baseline_summary, strict=True):
        own["controllers"] = {**{n: c for n, c in base["controllers"].items()
                                 if n not in ("rolnn", "rolnn_paper_gains")}, "rolnn": own["controllers"]["rolnn"]}
    return {"puppet": puppet, "targets": targets, "kd_full": k, "sweep": sweep, "gains": gains, "result": result,
            "summary": summary, "at_grid_edge": at_grid_edge(k, sweep) if sweep else None}


