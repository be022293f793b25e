"""The puppet chapter's set-up, resolved once from its parameters: the scale, the scene, the committed model (its best
snapshot), its training log, and the data the chapter reads, loaded once (issue: the systems layer).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from rolnn.core.checkpoints import best_snapshot, checkpoint_dir
from rolnn.core.model import ROLNN, load_pretrained
from rolnn.systems.puppet.config import PuppetScale, puppet_scale
from rolnn.systems.puppet.data import PuppetDataset, generate_puppet_dataset
from rolnn.systems.puppet.scene import Puppet
from rolnn.systems.puppet.training import PUPPET_RUN


@dataclass
class PuppetSetup:
    """The chapter's ``scale``, the ``puppet`` scene and the ``model`` of the committed ``run`` (``snapshot`` at
    ``epoch``); on first use and then kept: ``data`` (the scale's command runs, every ``combos_every``-th of the 18),
    ``q_train`` (the full 4 Hz recording's states (N K, n), the gain design's samples) and the run's training
    ``log`` up to the model (``train_settings``: the run's settings)."""

    scale: PuppetScale
    puppet: Puppet
    model: ROLNN
    snapshot: str
    epoch: int
    run: str = PUPPET_RUN
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def load(cls, quick: bool = False, run: str = PUPPET_RUN) -> PuppetSetup:
        """The set-up of a chapter run with these parameters: the committed ``run``, its best snapshot."""
        snapshot, epoch = best_snapshot(run)
        return cls(puppet_scale(quick), Puppet(), load_pretrained(run, snapshot), snapshot, int(epoch), run)

    @property
    def data(self) -> PuppetDataset:
        if "data" not in self._cache:
            combos = [(i, j) for i in range(3) for j in range(6)][:: self.scale.combos_every]
            self._cache["data"] = generate_puppet_dataset(duration=10.0, combos=combos, progress=False)
        return self._cache["data"]

    @property
    def q_train(self) -> np.ndarray:
        if "q_train" not in self._cache:
            self._cache["q_train"] = generate_puppet_dataset(progress=False).q_rec.reshape(-1, self.puppet.n)
        return self._cache["q_train"]

    def _run_log(self) -> dict:
        if "log" not in self._cache:
            self._cache["log"] = json.loads((checkpoint_dir() / self.run / "log.json").read_text())
        return self._cache["log"]

    @property
    def log(self) -> list[dict]:
        return [e for e in self._run_log()["epochs"] if e["epoch"] <= self.epoch]

    @property
    def train_settings(self) -> dict:
        return self._run_log()["meta"]["train_settings"]
