"""The experiment metrics of SPEC.md section 8, as small functions over arrays."""

from __future__ import annotations

import numpy as np
from scipy import stats

SETTLING_SPEED_M_S = 0.1
"""A vehicle has settled once its speed stays at or below this for the rest of the flight [SPEC 8]."""

FINAL_WINDOW_S = 1.0
"""Horizontal and vertical errors are averaged over the last second of a flight [chosen, SPEC 8]."""

PRECISE_ERROR_M = 0.1
"""A *precise* success ends within 0.1 m of its target (waypoint: the last second's mean, and
settled before the end; course: at the return to P) [chosen: issue 15, stricter than the paper's
box (waypoint) and 0.15 m reach radius (course)]."""


def settling_time(speed: np.ndarray, dt: float) -> float:
    """Time (s) from which ``speed`` (samples at ``0, dt, 2 dt, ...``) stays <= 0.1 m/s to the end;
    the flight's duration when the last sample is above it."""
    above = np.flatnonzero(np.asarray(speed) > SETTLING_SPEED_M_S)
    if above.size == 0:
        return 0.0
    last = above[-1]
    if last == len(speed) - 1:
        return (len(speed) - 1) * dt
    return (last + 1) * dt


def final_errors(position_error: np.ndarray, dt: float) -> tuple[float, float]:
    """Mean horizontal ``|(e_x, e_y)|`` and vertical ``|e_z|`` error (m) over the last second of
    samples ``(T, 3)``."""
    k = max(1, int(round(FINAL_WINDOW_S / dt)))
    tail = np.asarray(position_error)[-k:]
    return float(np.mean(np.linalg.norm(tail[:, :2], axis=1))), float(np.mean(np.abs(tail[:, 2])))


def final_error(distance: np.ndarray, dt: float) -> float:
    """Mean of the distances to the target ``(T,)`` (m) over the last second; NaN for no samples."""
    d = np.asarray(distance, dtype=np.float64)
    if d.size == 0:
        return float("nan")
    k = max(1, int(round(FINAL_WINDOW_S / dt)))
    return float(np.mean(d[-k:]))


def mean_ci95(values) -> tuple[float, float]:
    """Mean and the half-width of its 95% confidence interval (Student t); NaN where undefined."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), float("nan")
    half = stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)
    return float(v.mean()), float(half)


def mean_std(values) -> tuple[float, float]:
    """Mean and sample standard deviation of the finite values; NaN where undefined."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")
