"""Mechanical systems: the augmented pendulum (and, later, the simulated puppet)."""

from __future__ import annotations

from rolnn.systems.base import Controller, Diverged, Trajectory
from rolnn.systems.pendulum import AugmentedPendulum
from rolnn.systems.puppet import Puppet

__all__ = ["AugmentedPendulum", "Controller", "Diverged", "Puppet", "Trajectory"]
