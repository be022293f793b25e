"""One pendulum chapter's set-up, resolved once from its parameters: the variant's system, the committed model
(its best snapshot) and epoch, the scale, and the data sets it reads, loaded once (issue: the systems layer).

A chapter builds ``setup = PendulumSetup.load(variant, quick)`` and passes it to every experiment
(:func:`rolnn.systems.pendulum.experiments.run_regulation`, ``run_tracking``, ``consecutive_regulation``, ...),
which no longer turn a variant name back into a system, reload the model or regenerate the training data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rolnn.core.checkpoints import best_snapshot
from rolnn.core.model import ROLNN, load_pretrained
from rolnn.systems.pendulum.config import (
    PENDULUM_RUNS,
    PENDULUM_VARIANTS,
    TRAIN_SET,
    PendulumScale,
    pendulum_params,
    pendulum_scale,
)
from rolnn.systems.pendulum.data import Dataset, generate_dataset
from rolnn.systems.pendulum.mechanics import AugmentedPendulum
from rolnn.systems.pendulum.problems import JointBox, LatentBox


@dataclass
class PendulumSetup:
    """The pendulum ``system`` of a variant, the ``model`` trained on it (``snapshot`` at ``epoch``) and the chapter's
    ``scale``; the data sets are generated (or read from the cache) on first use and kept:

    - ``train``: the scale's training set (gain design), ``test``: its test set;
    - ``paper_train``: the paper-scale training set (the committed model's data: the joint and latent boxes that
      decide which tracking circles lie inside the data, whatever the scale)."""

    variant: str
    scale: PendulumScale
    system: AugmentedPendulum
    model: ROLNN
    snapshot: str
    epoch: int
    _data: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def load(cls, variant: str = "paper", quick: bool = False) -> PendulumSetup:
        """The set-up of a chapter run with these parameters: the committed run of ``variant``, its best snapshot."""
        if variant not in PENDULUM_VARIANTS:
            raise ValueError(f"unknown pendulum variant {variant!r}; choose from {', '.join(PENDULUM_VARIANTS)}")
        snapshot, epoch = best_snapshot(PENDULUM_RUNS[variant])
        return cls(variant, pendulum_scale(quick), AugmentedPendulum(pendulum_params(variant)),
                   load_pretrained(PENDULUM_RUNS[variant], snapshot), snapshot, int(epoch))

    @classmethod
    def of(cls, system: AugmentedPendulum, model: ROLNN, scale: PendulumScale, snapshot: str = "given",
           epoch: int = -1, train: Dataset | None = None) -> PendulumSetup:
        """A set-up of a given system and model (a pendulum of the coupling sweep, a model of a recipe run);
        ``train``: its training data where the caller has it already (else the scale's, on first use)."""
        setup = cls(system.variant, scale, system, model, snapshot, epoch)
        if train is not None:
            setup._data["train"] = train
        return setup

    def _dataset(self, name: str, settings: object) -> Dataset:
        if name not in self._data:
            self._data[name] = generate_dataset(settings, self.system.params, progress=False)
        return self._data[name]

    @property
    def train(self) -> Dataset:
        return self._dataset("train", self.scale.train_set)

    @property
    def test(self) -> Dataset:
        return self._dataset("test", self.scale.test_set)

    @property
    def paper_train(self) -> Dataset:
        return self._dataset("paper_train", TRAIN_SET)

    @property
    def q_train(self) -> np.ndarray:
        """The training states q (runs, T, n) of the scale (the gain design's samples)."""
        return self.train.q

    @property
    def joint_box(self) -> JointBox:
        """The pendulum joints' box of the paper-scale training data (the tracking circles stay inside it)."""
        if "joint_box" not in self._data:
            self._data["joint_box"] = JointBox.of_data(self.paper_train)
        return self._data["joint_box"]

    @property
    def latent_box(self) -> LatentBox:
        """The model's latent box over the paper-scale training data (the circles stay inside it too)."""
        if "latent_box" not in self._data:
            self._data["latent_box"] = LatentBox.of(self.model, self.paper_train)
        return self._data["latent_box"]
