"""Mechanical systems: the augmented pendulum (and, later, the simulated puppet)."""

from __future__ import annotations

from rolnn.systems.base import Controller, Trajectory
from rolnn.systems.pendulum import AugmentedPendulum

__all__ = ["AugmentedPendulum", "Controller", "Trajectory"]
