"""Input checks shared by every layer: errors name the field, the value and what is allowed."""

from __future__ import annotations

import numpy as np


def check_finite(name: str, value: np.ndarray) -> None:
    """Raise ``ValueError`` naming ``name`` and the first offending index if ``value`` holds a
    NaN or an infinity."""
    bad = ~np.isfinite(value)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}{list(idx)} = {float(value[idx])!r} is not finite; it must be a finite number")


def check_shape(name: str, value: np.ndarray, shape: tuple[int, ...]) -> None:
    if value.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
