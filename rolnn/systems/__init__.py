"""Mechanical systems: one subpackage per system (``pendulum``, ``puppet``), each with its mechanics, data,
training run, experiments and figures, behind the :class:`System` protocol of :mod:`rolnn.systems.base`.

:data:`SYSTEMS` names each system's training entry point (``python -m rolnn train --system <name>``). A new
system is a new subpackage with a ``training.py`` defining ``train_cli``; it is found here by name, with no
line to add. A system outside the package registers itself with :func:`register`.
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
from collections.abc import Callable

from rolnn.systems.base import Scale, System, Trajectory

_EXTERNAL: dict[str, Callable] = {}


def register(name: str, train_cli: Callable) -> None:
    """Make ``train_cli(args) -> (epochs, log)`` the training entry point of the system ``name`` (one outside rolnn,
    registered by the code that imports it: ``python -m rolnn`` finds only the systems of this package)."""
    if name in _EXTERNAL and _EXTERNAL[name] is not train_cli:
        raise ValueError(f"system name {name!r} is already registered")
    _EXTERNAL[name] = train_cli


def unregister(name: str) -> None:
    """Remove a system added with :func:`register` (a KeyError for one that was not)."""
    del _EXTERNAL[name]


def names() -> list[str]:
    """The systems: each subpackage of rolnn.systems with a training module, and the registered ones."""
    here = [m.name for m in pkgutil.iter_modules(__path__) if m.ispkg
            and importlib.util.find_spec(f"rolnn.systems.{m.name}.training") is not None]
    return sorted(set(here) | set(_EXTERNAL))


def train_entry(name: str) -> Callable:
    """The training entry point ``train_cli(args)`` of the system ``name``."""
    if name in _EXTERNAL:
        return _EXTERNAL[name]
    if name not in names():
        raise ValueError(f"unknown system {name!r}; choose from {', '.join(names())}")
    return importlib.import_module(f"rolnn.systems.{name}.training").train_cli


__all__ = ["Scale", "System", "Trajectory", "names", "register", "train_entry", "unregister"]
