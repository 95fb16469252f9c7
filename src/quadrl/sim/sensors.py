"""Sensor disturbances applied to observations (experiments only, never in training)."""

from __future__ import annotations

import numpy as np

SENSOR_NOISE_STD = 0.05
"""Standard deviation of the additive Gaussian noise on every observation component [paper 4.2]."""


class SensorNoise:
    """Additive Gaussian sensor noise, standard deviation 0.05 on every observation component
    at every step [paper 4.2], drawn from the given generator."""

    def __init__(self, std: float = SENSOR_NOISE_STD):
        if not (np.isfinite(std) and std >= 0.0):
            raise ValueError(f"sensor noise std = {std!r} must be finite and >= 0")
        self.std = std

    def sample(self, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Noise of the given shape."""
        return rng.normal(0.0, self.std, shape)

    def __call__(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``observation`` plus noise (same dtype)."""
        return observation + self.sample(observation.shape, rng).astype(observation.dtype)
