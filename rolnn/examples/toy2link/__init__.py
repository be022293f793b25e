"""A toy third system that uses only the public API (nothing in ``rolnn`` imports it), to show that a new
system needs no change to the package: a planar 2-link pendulum (:mod:`rolnn.examples.toy2link.mechanics`)
observed through a smooth embedding of its 2-D configuration space in R^4, its tiny data sets
(:mod:`rolnn.examples.toy2link.data`) and a training entry point (:mod:`rolnn.examples.toy2link.training`) that
:func:`rolnn.systems.register` makes a ``python -m rolnn train --system toy`` system."""

from __future__ import annotations

from .data import ToyDataset, ToyScale, generate_dataset
from .mechanics import ToyPendulum

__all__ = ["ToyDataset", "ToyPendulum", "ToyScale", "generate_dataset"]
