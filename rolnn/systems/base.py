"""What every mechanical system of the book provides: the :class:`System` protocol, the :class:`Trajectory` of a
run, the :class:`Scale` of an experiment (paper scale or a quick check), and the checks of states and forces."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from rolnn.control.base import Controller
from rolnn.paths import results_dir


@dataclass
class Trajectory:
    """A simulated run, sampled at ``t`` (T,): observed ``q, qd, qdd, tau`` (T, n).

    ``tau`` is the generalized force in q-coordinates applied (zero-order hold) on
    ``[t_k, t_k + dt)``; ``qdd`` is the acceleration at ``t_k`` under that force. ``q_aug`` etc. are
    the same run in the simulator's own (augmented) coordinates, where those exist.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    q_aug: np.ndarray | None = None
    qd_aug: np.ndarray | None = None
    qdd_aug: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self) > 1 else float("nan")


@dataclass
class RunSet:
    """Runs of a system sampled at ``t`` (K,): observed ``q, qd, qdd, tau`` (N, K, n), the physical (augmented)
    ``q_aug, qd_aug`` (N, K, n_aug) and each run's ``kind`` (e.g. ``"unforced"``, ``"regulation"``): the record a
    system's data set extends (:class:`rolnn.systems.pendulum.data.Dataset`, the toy example's)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    q_aug: np.ndarray
    qd_aug: np.ndarray
    kind: np.ndarray

    @property
    def n_trajectories(self) -> int:
        return int(self.q.shape[0])

    def trajectory(self, i: int) -> Trajectory:
        return Trajectory(t=self.t, q=self.q[i], qd=self.qd[i], qdd=self.qdd[i], tau=self.tau[i],
                          q_aug=self.q_aug[i], qd_aug=self.qd_aug[i], meta={"kind": str(self.kind[i])})


@runtime_checkable
class System(Protocol):
    """A simulated mechanical system: ``n`` observed coordinates q, ``m`` inputs (``m == n`` for a generalized force
    on every coordinate; the puppet's m = 3 wrist velocities), a default initial state, and a simulator that runs a
    controller ``controller(t, q, qd) -> tau`` (n,) or u (m,) from a state for ``duration`` seconds.

    ``initial`` is a state as :meth:`initial_state` returns it (observed (q, qd) for the pendulum, the simulator's
    (qpos, qvel) for the puppet, whose keypoints do not determine its state); ``None`` means the default."""

    n: int
    m: int

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]: ...

    def simulate(self, controller: Controller | None, duration: float,
                 initial: tuple[np.ndarray, np.ndarray] | None = None) -> Trajectory: ...


class EnergySystem(Protocol):
    """What an energy-balance check needs of a system (:func:`rolnn.evaluation.energy_balance`): its energy and
    damping in the observed coordinates and the Jacobian ``dh`` of its observation map (physical -> observed)."""

    def energy(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...

    def damping(self, q: np.ndarray) -> np.ndarray: ...

    def dh(self, q_aug: np.ndarray) -> np.ndarray: ...


class ExactModel(Protocol):
    """A system whose exact dynamics are known in the observed coordinates, as the geometric checks and the
    full-order PD+ baseline need them: ``mass_matrix(q)`` (n, n), ``dynamics_terms(q, qd) -> (M, C, g, D)`` and the
    inverse dynamics ``feedforward(q, qd, qd_d, qdd_d)`` of eq. pd_ff_controllaw (n,). The pendulum
    (:class:`rolnn.systems.pendulum.AugmentedPendulum`) is one; the puppet has none."""

    n: int

    def mass_matrix(self, q: np.ndarray) -> np.ndarray: ...

    def dynamics_terms(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                      np.ndarray]: ...

    def feedforward(self, q: np.ndarray, qd: np.ndarray, qd_d: np.ndarray, qdd_d: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Scale:
    """How large an experiment is, resolved once from a notebook's ``quick`` flag and passed down: ``name`` is
    ``"paper"`` (the paper-scale run, whose key numbers are committed under results/) or a small check
    (``"quick"``, CI's papermill smoke runs; tests build their own tiny scales). Systems subclass it with their
    sizes (data sets, durations, trial counts)."""

    name: str = "paper"

    @property
    def quick(self) -> bool:
        """True for any scale but the paper's (its results go to results/quick/, never over the committed ones)."""
        return self.name != "paper"

    @property
    def results(self) -> Path:
        """Where this scale's key numbers go: results/ (paper) or results/quick/ (anything smaller)."""
        return results_dir(self.quick)
