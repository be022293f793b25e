"""The 15-DoF augmented pendulum of Sec. experiments:pendulum (DESIGN section 3): parameters and variants
(:mod:`~rolnn.systems.pendulum.config`), the mechanics and MuJoCo simulator (:mod:`~.mechanics`), the training data
(:mod:`~.data`) and run (:mod:`~.training`), its own controllers (:mod:`~.controllers`: the data-generating PD+ and
the linear-intrusive baseline), task-space references (:mod:`~.tasks`), the experiments of chapters 03-05
(:mod:`~.experiments`), the orthogonality sweep (:mod:`~.sweep`) and its figures (:mod:`~.plots`)."""

from __future__ import annotations

from rolnn.systems.pendulum.config import PENDULUM_VARIANTS, PendulumParams, pendulum_params
from rolnn.systems.pendulum.controllers import AugmentedPDPlus, LinearIntrusive  # registers them
from rolnn.systems.pendulum.mechanics import AugmentedPendulum

__all__ = ["PENDULUM_VARIANTS", "AugmentedPDPlus", "AugmentedPendulum", "LinearIntrusive", "PendulumParams",
           "pendulum_params"]
