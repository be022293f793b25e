"""Controllers (Sec. method_part1, method_part2): the classical laws, the RO-LNN latent laws, references, gain design.

Every controller is a callable ``controller(t, q, qd) -> tau`` (:class:`Controller`). :data:`CONTROLLERS` maps a
name to its class; each class says in which space its gains live (``gain_space``: ``"full"`` (n, n),
``"latent"`` (d, d), or a system's own, e.g. the pendulum's ``"pendulum"`` 3 x 3) and builds itself from a
reference, gains and what it needs (``build(reference, kp, kd, model=..., system=...)``). A system's own
controllers (the pendulum's linear-intrusive baseline) register themselves with :func:`register`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rolnn.control.base import (
    Controller,
    Diverged,
    LatentModel,
    SystemController,
    as_state,
    check_state,
    controller_output,
    reference_at,
    validate_gain,
)
from rolnn.control.classical import PD, PDPlus
from rolnn.control.gains import design_latent_gains, pullback_gains
from rolnn.control.latent import HybridLatentPD, LatentPDPlus, UnderactuatedLatentPDPlus, numpy_mlp
from rolnn.control.references import ConstantReference, Reference, RefSample, SineReference, TabulatedReference

if TYPE_CHECKING:
    from rolnn.systems.base import System

CONTROLLERS: dict[str, type] = {
    "pd": PD,
    "pd_plus": PDPlus,
    "rolnn": LatentPDPlus,
    "hybrid": HybridLatentPD,
    "underactuated": UnderactuatedLatentPDPlus,
}
"""Name -> controller class (a new controller: one class and one line here, or :func:`register`)."""


def register(name: str, cls: type) -> type:
    """Add a controller class under ``name`` (it must define ``gain_space`` and ``build``); returns the class."""
    if not (callable(getattr(cls, "build", None)) and isinstance(getattr(cls, "gain_space", None), str)):
        raise TypeError(f"{cls.__name__} must define a classmethod build(reference, kp, kd, ...) and a gain_space")
    if name in CONTROLLERS and CONTROLLERS[name] is not cls:
        raise ValueError(f"controller name {name!r} is taken by {CONTROLLERS[name].__name__}")
    CONTROLLERS[name] = cls
    return cls


def make_controller(name: str, reference: Reference, kp: object, kd: object, *, model: LatentModel | None = None,
                    system: System | None = None, **options: object) -> Controller:
    """Build the controller ``name`` of :data:`CONTROLLERS` for ``reference`` with gains ``kp``, ``kd`` (in its
    ``gain_space``), the learned ``model`` and/or the ``system`` where it needs them, and its own ``options``."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose from {', '.join(sorted(CONTROLLERS))}")
    return CONTROLLERS[name].build(reference, kp, kd, model=model, system=system, **options)


__all__ = [
    "CONTROLLERS", "PD", "ConstantReference", "Controller", "Diverged", "HybridLatentPD", "LatentModel",
    "LatentPDPlus", "PDPlus", "RefSample", "SystemController", "Reference", "SineReference", "TabulatedReference",
    "UnderactuatedLatentPDPlus", "as_state", "check_state", "controller_output", "design_latent_gains",
    "make_controller", "numpy_mlp", "pullback_gains", "reference_at", "register", "validate_gain",
]
