"""Validation of notebook parameters (the cell tagged ``parameters``, overridden by papermill ``-p``).

Each notebook calls :func:`check_parameters` right after its parameters (and papermill's injected cell), so that a
wrong type (``-p quick no`` is the string "no"), an out-of-range value (``-p n_samples -5``) or a misspelt name
(``-p quik True``, which papermill only warns about) stops the run with a message that lists the valid parameters.
"""

from __future__ import annotations

import math
import sys
import types
from dataclasses import dataclass

_IPYTHON_NAMES = frozenset({"In", "Out", "get_ipython", "exit", "quit", "open"})
_DATA_TYPES = (bool, int, float, str, list, tuple, dict, type(None))


@dataclass(frozen=True)
class Param:
    """A parameter's type (bool, int, float or str) and its allowed values (``minimum`` for numbers, ``choices``)."""

    kind: type
    minimum: float | None = None
    choices: tuple | None = None

    def describe(self) -> str:
        extra = f" >= {self.minimum}" if self.minimum is not None else ""
        extra += f" in {list(self.choices)}" if self.choices is not None else ""
        return f"{self.kind.__name__}{extra}"

    def check(self, name: str, value: object) -> None:
        if self.kind is bool:
            ok = isinstance(value, bool)
        elif self.kind is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif self.kind is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        else:
            ok = isinstance(value, self.kind)
        if not ok:
            raise ValueError(f"notebook parameter {name} = {value!r} ({type(value).__name__}) must be a "
                             f"{self.describe()}; e.g. papermill -p {name} {_example(self)}")
        if self.minimum is not None and value < self.minimum:
            raise ValueError(f"notebook parameter {name} = {value!r} must be >= {self.minimum}")
        if self.choices is not None and value not in self.choices:
            raise ValueError(f"notebook parameter {name} = {value!r} must be one of {list(self.choices)}")


def _example(p: Param) -> str:
    if p.choices:
        return str(p.choices[0])
    return {bool: "True", int: "3", float: "0.5", str: "text"}.get(p.kind, "...")


def _library_constant(name: str, value: object) -> bool:
    """Whether ``name`` is an UPPER_CASE constant imported from a rolnn module (the same object)."""
    if not name.isupper():
        return False
    return any(getattr(m, name, None) is value for k, m in list(sys.modules.items())
               if m is not None and (k == "rolnn" or k.startswith("rolnn.")))


def check_parameters(namespace: dict, **spec: Param | type) -> None:
    """Check the notebook's parameters in ``namespace`` (its ``globals()``) against ``spec`` (name -> Param or a
    bare type). Raises ValueError for a missing, mistyped or out-of-range parameter, and for a data value that no
    parameter declares (a misspelt ``-p`` name), listing the valid parameters. A constant imported from the library
    (an UPPER_CASE name bound to the very object of a rolnn module, e.g. ``PENDULUM_VARIANTS``) is no parameter."""
    params = {k: (v if isinstance(v, Param) else Param(v)) for k, v in spec.items()}
    valid = ", ".join(f"{k} ({p.describe()})" for k, p in params.items())
    for name, p in params.items():
        if name not in namespace:
            raise ValueError(f"notebook parameter {name} is not defined; valid parameters: {valid}")
        p.check(name, namespace[name])
    unknown = sorted(k for k, v in namespace.items()
                     if not k.startswith("_") and k not in params and k not in _IPYTHON_NAMES
                     and isinstance(v, _DATA_TYPES) and not isinstance(v, types.ModuleType)
                     and not _library_constant(k, v))
    if unknown:
        raise ValueError(f"unknown notebook parameter(s) {unknown}; valid parameters: {valid}")
