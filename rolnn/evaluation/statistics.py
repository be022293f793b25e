"""Statistics of closed-loop errors over trials: medians and quartiles, settling times, and how to print them."""

from __future__ import annotations

import numpy as np


def error_statistics(errors: np.ndarray, t: np.ndarray, final_window: float = 0.5) -> dict[str, float]:
    """Median and quartiles over trials of the final error (mean over the last ``final_window`` s) and of
    the time-averaged error; NaN rows (diverged runs) count as infinitely bad."""
    final = np.nanmean(errors[:, t >= t[-1] - final_window + 1e-12], axis=1)
    avg = np.nanmean(errors, axis=1)
    bad = ~np.isfinite(errors).all(axis=1)
    final[bad], avg[bad] = np.inf, np.inf

    def q(x: np.ndarray) -> dict[str, float]:
        pct = np.percentile(x, [25, 50, 75], method="nearest")  # no interpolation between inf (diverged) rows
        return {"median": float(pct[1]), "q25": float(pct[0]), "q75": float(pct[2])}

    return {"final": q(final), "time_average": q(avg), "n_diverged": int(bad.sum())}


def settling_time(errors: np.ndarray, t: np.ndarray, fraction: float = 0.1) -> np.ndarray:
    """Per trial, the first time after which ||e|| stays below ``fraction`` of its initial value (inf if never)."""
    out = np.full(errors.shape[0], np.inf)
    for i, e in enumerate(errors):
        if not np.all(np.isfinite(e)):
            continue
        above = np.flatnonzero(e > fraction * e[0])
        if above.size == 0:
            out[i] = 0.0
        elif above[-1] < e.size - 1:
            out[i] = t[above[-1] + 1]
    return out


def fmt_value(x: float, n_diverged: int = 0, n_trials: int | None = None, unit: str = "") -> str:
    """A median for a reader: 3 significant digits (and ``unit``), or, when it is infinite because most runs
    diverged or never got there, "diverged (k of n)" / "not reached" instead of ``inf``."""
    if np.isfinite(x):
        return f"{x:.3g}{unit}"
    if n_trials is not None and n_diverged * 2 >= n_trials:
        return f"diverged ({n_diverged} of {n_trials})"
    return "not reached" + (f" ({n_diverged} of {n_trials} diverged)" if n_diverged else "")
