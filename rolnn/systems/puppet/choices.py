"""The puppet's stored choices (issue 31: run once per model and stored with it): the gain scale chosen on the
validation references and the snapshot scans, keyed by the model, the puppet, the settings, the data and the code
that made them (:func:`rolnn.core.choices.stored_choice`; ``make revalidate`` recomputes them).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rolnn.core.checkpoints import available_snapshots, snapshot_epoch
from rolnn.core.model import ROLNN
from rolnn.systems.puppet.checks import (
    actuation_check,
    actuation_summary,
    snapshot_row,
    snapshot_scan,
    step_response_runs,
)
from rolnn.systems.puppet.config import PuppetRegulationSettings
from rolnn.systems.puppet.data import PuppetDataset
from rolnn.systems.puppet.experiments import (
    choose_gain_scale,
    latent_gains,
    reachable_references,
    regulation_summary,
    run_puppet_regulation,
)
from rolnn.systems.puppet.scene import Puppet


def _choice_key(puppet: Puppet, model: ROLNN, settings: PuppetRegulationSettings, **extra: object) -> dict:
    """What a stored choice of this chapter depends on: the model's weights, the puppet (its MJCF and what it
    observes), the regulation settings and the code that simulates and controls it."""
    import dataclasses

    import rolnn.control.gains as gains_code
    import rolnn.control.latent as latent_code
    from rolnn.core.choices import code_fingerprint, model_fingerprint
    from rolnn.systems.puppet import scene as scene_code

    return {"model": model_fingerprint(model), "mjcf": hashlib.sha256(puppet.mjcf().encode()).hexdigest()[:16],
            "observe_bar": puppet.observe_bar, "settings": dataclasses.asdict(settings),
            "code": code_fingerprint(scene_code, latent_code, gains_code, reachable_references, latent_gains,
                                     run_puppet_regulation, regulation_summary, step_response_runs, actuation_check,
                                     actuation_summary, snapshot_row, choose_gain_scale),
            **extra}


def stored_gain_scale(puppet: Puppet, model: ROLNN, q_train: np.ndarray, settings: PuppetRegulationSettings,
                      grid: tuple[float, ...]) -> tuple[float, dict]:
    """:func:`choose_gain_scale`, run once per model, puppet, settings, grid, training data and code and stored with
    the model (``data/choices/puppet_gain_scale.json``, :func:`rolnn.core.choices.stored_choice`; ``make
    revalidate`` recomputes). An empty grid (the quick build) needs no sweep and is not stored."""
    from rolnn.core.choices import array_fingerprint, stored_choice

    if not grid:
        return choose_gain_scale(puppet, model, q_train, settings, grid)
    key = _choice_key(puppet, model, settings, grid=[float(k) for k in grid], data=array_fingerprint(q_train))
    return stored_choice("puppet_gain_scale", key,
                         lambda: choose_gain_scale(puppet, model, q_train, settings, grid),
                         encode=lambda v: {"k": v[0], "sweep": {repr(float(k)): s for k, s in v[1].items()}},
                         decode=lambda d: (float(d["k"]), {float(k): s for k, s in d["sweep"].items()}))


def stored_snapshot_scan(name: str, compute: Callable[[], list[dict]], puppet: Puppet, model: ROLNN,
                         settings: PuppetRegulationSettings, data: PuppetDataset, snapshots: list[Path]
                         ) -> list[dict]:
    """A snapshot scan (:func:`snapshot_scan`, or ``ablations.adopted_snapshot_scan``: ``compute``) stored with the
    model it ends at (``data/choices/<name>.json``), keyed also by the data and the sha256 of every snapshot file
    it reads (``snapshots``): a new snapshot or another model rescans."""
    from rolnn.core.checkpoints import sha256_file
    from rolnn.core.choices import array_fingerprint, stored_choice

    files = sorted(sha256_file(p)[:16] for p in snapshots)
    key = _choice_key(puppet, model, settings, snapshots=files, data=array_fingerprint(data.q_rec[:, ::4]))
    return stored_choice(name, key, compute)


def stored_run_scan(run: str, snapshot: str, epoch: int, model: ROLNN, step_runs: dict, data: PuppetDataset,
                    puppet: Puppet, settings: PuppetRegulationSettings) -> list[dict]:
    """:func:`snapshot_scan` of the committed ``run``, stored with its model (:func:`stored_snapshot_scan`)."""
    from rolnn.core.checkpoints import checkpoint_dir

    files = [checkpoint_dir() / run / f"{s}.pt" for s in available_snapshots(run) if snapshot_epoch(run, s) <= epoch]
    return stored_snapshot_scan(f"{run}_snapshot_scan",
                                lambda: snapshot_scan(run, snapshot, epoch, model, step_runs, data),
                                puppet, model, settings, data, files)
