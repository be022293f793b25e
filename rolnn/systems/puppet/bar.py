"""The wrist as a velocity input (ours, a departure from the paper's model; issue: the puppet's input map).

The robot commands the bar's angular velocity u; the strings pull on the body according to where the bar *is*.
The paper's model takes u as a generalised force through a learned B_theta(q) (Sec. method_part2). The variant here
makes the bar's angles a known, integrated part of the state,

    q_bar' = u,   q_bar(t) = q_bar(0) + int_0^t u dt,

and the strings' pull a learned function of the body and the bar configuration, d phi(z)^T B_theta(phi(z)) q_bar
(linear in q_bar at a configuration-dependent rate; ``ModelConfig(bar_input=True)``: the model's inputs are q_bar):

    M(z) z'' + C(z, z') z' + D(z) z' + dV/dz = d phi^T B_theta(phi(z)) q_bar.

Its control law keeps the latent PD+ idea (eq. reduced_pd_ff_controllaw) and lifts it in two steps: the latent
PD+ torque tau_c asks for the bar angles q_bar* = B_theta(q)^+ d rho(q)^T tau_c (the lift of
eq. underactuated_torque_reconstruction, now to a configuration of the bar), and the wrist's velocity drives the
bar there, u = k_bar (q_bar* - q_bar), scaled to the velocity limit, with q_bar the integral of the commands sent
(:class:`BarAngleLatentPDPlus`). At a reference the model holds at rest, tau_c = g-compensation only and q_bar*
is the bar configuration that holds it, so u -> 0 there.

q_bar is the integral of the body-frame command, as the issue states it (q_bar' = u); it is the bar's rotation
vector only while the rotations commute (small angles), and the controller and the data use the same definition.
"""

from __future__ import annotations

import math

import numpy as np

from rolnn.control import register
from rolnn.control.latent import UnderactuatedLatentPDPlus
from rolnn.systems.puppet.scene import PuppetParams

PUPPET_BAR_GAIN: float = 5.0
"""k_bar [1/s] of :class:`BarAngleLatentPDPlus`: the wrist reaches the asked bar angles with a time constant of
0.2 s, faster than the body's swing (~1 Hz) and slow against the 2 ms physics step (ours)."""


def command_integral(command: callable, duration: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """q_bar on the physics grid of a command held over each step of ``h`` [s]: times t_k = k h (K + 1,) for
    k = 0 .. K = round(duration / h) and q_bar(t_k) = sum_{i < k} u(t_i) h (K + 1, 3), from q_bar(0) = 0 (exact
    for the held input; q_bar is linear between the grid points)."""
    n = int(round(duration / h))
    if n < 1:
        raise ValueError(f"duration must cover at least one step of {h} s, got {duration}")
    t = np.arange(n + 1) * h
    u = np.array([np.asarray(command(float(x), None, None), dtype=float) for x in t[:-1]])
    if u.shape != (n, 3) or not np.all(np.isfinite(u)):
        raise ValueError(f"the command must return finite (3,) bar speeds, got shape {u.shape}")
    return t, np.concatenate([np.zeros((1, 3)), np.cumsum(u * h, axis=0)])


def bar_inputs(u: np.ndarray, dt: float, theta0: np.ndarray | None = None) -> np.ndarray:
    """The inputs of a bar-angle model for commands u (..., K, 3) held over steps of ``dt``: q_bar at each step's
    start, q_bar[k] = theta0 + sum_{i < k} u[i] dt (..., K, 3); ``theta0`` (..., 3) the bar angles at the start
    (default 0: the settled pose)."""
    u = np.asarray(u, dtype=float)
    if u.ndim < 2 or u.shape[-1] != 3:
        raise ValueError(f"u must have shape (..., K, 3), got {u.shape}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0, got {dt}")
    before = np.cumsum(u, axis=-2) - u  # the sum over the earlier steps
    start = np.zeros(u.shape[:-2] + (3,)) if theta0 is None else np.broadcast_to(theta0, u.shape[:-2] + (3,))
    return start[..., None, :] + dt * before


def reference_bar_angles(target: object, settings: object, h: float | None = None) -> np.ndarray:
    """q_bar (3,) at a regulation reference's rest state: the integral of the pulse that made it
    (``target.command`` over ``settings.settle`` s, :func:`command_integral` on the physics grid ``h``, default the
    scene's time step)."""
    return command_integral(target.command, settings.settle, PuppetParams().timestep if h is None else h)[1][-1]


def uses_bar_input(model: object) -> bool:
    """Whether ``model`` takes the bar's angles as its inputs (``ModelConfig.bar_input``)."""
    return bool(getattr(getattr(model, "config", None), "bar_input", False))


class BarAngleLatentPDPlus(UnderactuatedLatentPDPlus):
    """The latent PD+ law for a bar-angle model (module docstring): q_bar* = B_theta(q)^+ d rho(q)^T tau_c, then
    u = k_bar (q_bar* - q_bar), scaled to ``u_max``; q_bar integrates the commands this controller sent (from
    ``theta0``, default 0: the settled pose), each held until the next call. Returns u (3,) [rad/s]."""

    def __init__(self, model: object, Kp: object, Kd: object, reference: object, backend: str = "fast",
                 actuation: object | None = None, u_max: float | None = None, bar_gain: float = PUPPET_BAR_GAIN,
                 theta0: np.ndarray | None = None) -> None:
        super().__init__(model, Kp, Kd, reference, backend, actuation, u_max=None)
        if not (math.isfinite(bar_gain) and bar_gain > 0):
            raise ValueError(f"bar_gain must be > 0 [1/s], got {bar_gain}")
        if u_max is not None and not (math.isfinite(u_max) and u_max > 0):
            raise ValueError(f"u_max must be a positive number or None, got {u_max}")
        self.bar_gain, self.limit = float(bar_gain), u_max
        self.theta = np.zeros(3) if theta0 is None else np.array(theta0, dtype=float)
        if self.theta.shape != (3,):
            raise ValueError(f"theta0 must be the 3 bar angles, got shape {self.theta.shape}")
        self._last: tuple[float, np.ndarray] | None = None

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        if self._last is not None:
            t_prev, u_prev = self._last
            self.theta = self.theta + u_prev * (t - t_prev)
        theta_star = super().__call__(t, q, qd)  # B^+ d rho^T tau_c: with a bar-angle model, bar angles
        u = self.bar_gain * (theta_star - self.theta)
        if self.limit is not None:
            norm = float(np.linalg.norm(u))
            if norm > self.limit:
                u = u * (self.limit / norm)
                self.saturated += 1
        self._last = (float(t), u)
        return u


register("underactuated_bar", BarAngleLatentPDPlus)
