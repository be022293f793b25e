"""Wrist commands that excite the puppet's input map (ours, issue: is the input map unidentifiable from the paper's
data?): random speed steps and multisines along random directions, within the paper's speed range, added to the
paper's 18 smooth profiles (:func:`rolnn.systems.puppet.scene.command`) as training data of an ablation.
"""

from __future__ import annotations

import math

import numpy as np

EXCITING_MAX_SPEED = 0.9
"""rad/s: the largest bar speed of the paper's profiles (the bursts of s_5, 1.2 x 0.75), the bound of the exciting
commands."""

EXCITING_BAND = (0.1, 1.5)
"""Hz: the band of the exciting multisines, below the 2 Hz Nyquist rate of the 4 Hz camera (a faster command would
move the puppet between two frames in ways the interpolated recording cannot show)."""

EXCITING_KINDS = ("steps", "multisine")


def exciting_command(kind: str, seed: int, duration: float = 10.0) -> callable:
    """A wrist command that excites the input map over a wide band (ours, issue: the puppet's input map), as a
    controller (ignores the state); its speed stays within :data:`EXCITING_MAX_SPEED`:

    - ``"steps"``: piecewise-constant speeds, held 0.3 to 1.5 s each, each along a direction uniform on the sphere
      with a speed uniform in [-0.9, 0.9] rad/s;
    - ``"multisine"``: along one random direction, 8 sines log-spaced over :data:`EXCITING_BAND` with random phases,
      scaled to a peak speed uniform in [0.45, 0.9] rad/s over the run.

    Deterministic in (kind, seed)."""
    if kind not in EXCITING_KINDS:
        raise ValueError(f"kind must be one of {EXCITING_KINDS}, got {kind!r}")
    if not (isinstance(seed, int) and seed >= 0 and math.isfinite(duration) and duration > 0):
        raise ValueError(f"need a seed >= 0 and a positive duration, got {seed!r}, {duration!r}")
    rng = np.random.default_rng([7919, EXCITING_KINDS.index(kind), seed])
    if kind == "steps":
        holds = rng.uniform(0.3, 1.5, int(np.ceil(duration / 0.3)) + 1)
        switch = np.concatenate([[0.0], np.cumsum(holds)])
        dirs = rng.standard_normal((holds.size, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        speeds = rng.uniform(-EXCITING_MAX_SPEED, EXCITING_MAX_SPEED, holds.size)
        table = dirs * speeds[:, None]

        def ctrl(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
            return table[min(int(np.searchsorted(switch, t, side="right")) - 1, len(table) - 1)].copy()

        return ctrl
    v = rng.standard_normal(3)
    v /= np.linalg.norm(v)
    freqs = np.geomspace(*EXCITING_BAND, 8)
    phases = rng.uniform(0.0, 2 * np.pi, 8)
    grid = np.arange(0.0, duration, 1e-3)
    peak = np.abs(np.sin(2 * np.pi * np.outer(grid, freqs) + phases).sum(axis=1)).max()
    gain = rng.uniform(0.5, 1.0) * EXCITING_MAX_SPEED / peak

    def ctrl(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return gain * float(np.sin(2 * np.pi * freqs * t + phases).sum()) * v

    return ctrl
