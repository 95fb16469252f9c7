"""Integral action for a learned position controller: the target it observes is shifted by the
integral of its position error, so the vehicle settles on the true target.

Why. A SAC policy maps one observation to one action, a static map. To hover, a vehicle whose
hover speed differs from the fixed vehicle's needs other motor commands, and the only input the
policy can hold different for that is the position error: it settles off the target. Measured on
the shipped fully-learned policy (waypoint experiment, seed 2027, the last second of 128 flights):
the vertical offset correlates at -0.97 with the vehicle's hover speed, the horizontal ones at
0.48 and 0.88, and the mean error is 0.057 m horizontal, 0.047 m vertical. The cure is the one a
PID has: an integrator. This one sits outside the network, on what it reads:

    I <- clip(I + K e dt, -L, L)   at each step where |e| <= R     (e = obs[E_POS], I = 0 at reset)
                                   (and, where S is set, |(u, v, w)| <= S)
    the policy reads obs with e replaced by e + I

The policy settles where the *shifted* error is its own resting point e*, so the integral grows
until ``I = e*`` and ``e = 0``: the offset goes to zero whatever the vehicle, and the policy's
network, training and export interface (SPEC 3, 9) stay the paper's. K is slow beside the learned
loop (it settles in 2-3 s), so the loop stays stable; R keeps long legs of the payload course from
winding it up (conditional integration). The integral survives target changes: it holds the
vehicle's offset, which does not depend on the target.

What it buys, and K, R, L, were measured, not assumed: README "Learned controllers".

A policy may fly with other constants: its file's metadata can hold ``position_integral``
(:class:`IntegralSettings`: ``gain_per_s``, ``radius_m``, ``limit_m``, ``speed_m_s``), which
:class:`~quadrl.controllers.learned.LearnedController` and the exports then use. The shipped
adaptive controller does (README "Adaptive controller": its network's resting offset on the
paper's vehicles lies beyond R = 0.3 m, so the integral never engaged there; averaged with its
mirror image, :mod:`quadrl.policy.symmetry`, it flies with R = L = 0.6 m too, for the agile
vehicles' vertical offset).

The speed condition S (``speed_m_s``; none by default) is anti-windup for a wide radius: an offset
is what the vehicle shows at rest, so the integral accumulates only while the observed speed
``|(u, v, w)|`` (body frame; its norm is the world one's) is within S as well. On the way into a
waypoint the error points along the approach and would wind the integral up there, which the
vehicle then flies off; with S it winds up only once the vehicle has stopped. The shipped adaptive
controller flies with S = 0.2 m/s (README "Adaptive controller": the paper's course in 8.2 s
instead of 9.2).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from quadrl.envs.observation import BODY_VEL, E_POS
from quadrl.policy.flight_settings import settings_from_metadata

POSITION_INTEGRAL_GAIN = 0.5
"""K (1/s) [chosen: at seed 2027, the waypoint experiment's horizontal and vertical errors are
0.0025 and 0.0005 m at 0.5 against 0.019 and 0.003 m at 1.0 (1.0 rings), and 0.5 leaves the
settling time at 3.3 s; the paper's 6.21 s is the bound]."""
POSITION_INTEGRAL_RADIUS_M = 0.3
"""R: the integral accumulates only while ``|e_pos|`` is within this radius (m) [chosen:
the static offsets are below 0.15 m; a 1 m leg of the payload course winds nothing up]."""
POSITION_INTEGRAL_LIMIT_M = 0.3
"""L: each entry of the integral is clipped to [-L, L] (m) [chosen: twice the largest static offset measured]."""


SETTING_RANGES = {"gain_per_s": (0.0, 10.0), "radius_m": (0.0, 2.0), "limit_m": (0.0, 2.0), "speed_m_s": (0.0, 10.0)}
"""Allowed values of :class:`IntegralSettings` (each > lo and <= hi; ``speed_m_s`` may also be
None, no speed condition) [chosen: a gain above 10 1/s is faster than the learned loop it trims;
the error is clipped to 1 m, so from 1 m on the radius means "always"; 10 m/s is faster than any
vehicle here flies]."""
OPTIONAL_SETTINGS = ("speed_m_s",)
"""Settings that may be None (off), and that a policy file records only where they are set."""


@dataclass(frozen=True)
class IntegralSettings:
    """The position integral's constants K, R, L and the optional speed condition S (the module's
    by default: no speed condition)."""

    gain_per_s: float = POSITION_INTEGRAL_GAIN
    radius_m: float = POSITION_INTEGRAL_RADIUS_M
    limit_m: float = POSITION_INTEGRAL_LIMIT_M
    speed_m_s: float | None = None
    """S: where set, the integral accumulates only while the observed speed is within it (m/s)."""

    def __post_init__(self):
        for name, (lo, hi) in SETTING_RANGES.items():
            value = getattr(self, name)
            if value is None and name in OPTIONAL_SETTINGS:
                continue
            if (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating))
                    or not math.isfinite(value) or not lo < value <= hi):
                off = " (or null: none)" if name in OPTIONAL_SETTINGS else ""
                raise ValueError(f"position_integral.{name} = {value!r} must be a number in ({lo:g}, {hi:g}]{off}")
            object.__setattr__(self, name, float(value))

    def to_dict(self) -> dict:
        """The settings as a policy file records them (an optional one only where it is set, so
        the files and exports of policies without it stay as they were)."""
        return {k: v for k, v in asdict(self).items() if not (k in OPTIONAL_SETTINGS and v is None)}

    @classmethod
    def from_metadata(cls, metadata: dict, where: str = "policy metadata") -> "IntegralSettings":
        """The settings a policy file's metadata records (``position_integral``), else the
        defaults; one line naming the file and the field for anything else."""
        settings = settings_from_metadata(cls, metadata, "position_integral", SETTING_RANGES, where)
        return DEFAULT_INTEGRAL if settings is None else settings


DEFAULT_INTEGRAL = IntegralSettings()
"""K, R, L of the module: every policy whose file records no others."""


def _length(v: np.ndarray) -> np.ndarray:
    """``|v|`` of ``(N, 3)`` rows, ``v^2`` summed as ``(x^2 + y^2) + z^2``: the order the C and ONNX
    exports use, so that all three decide "within R" and "within S" alike to the last bit (numpy's
    SIMD sums may pair otherwise)."""
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])


class PositionIntegral:
    """The integral of the observed position error of ``N`` vehicles, and the shifted observation."""

    __slots__ = ("value", "dt", "settings")

    def __init__(self, n: int, dt: float, settings: IntegralSettings = DEFAULT_INTEGRAL):
        if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"control period dt = {dt!r} must be a positive number of seconds")
        self.value = np.zeros((n, 3))
        """``(N, 3)``: the integral (m), world axes as ``e``."""
        self.dt = float(dt)
        self.settings = settings

    def reset(self, index=None) -> None:
        """Zero every vehicle's integral, or those at ``index``."""
        if index is None:
            self.value[:] = 0.0
        else:
            self.value[index] = 0.0

    def shift(self, obs: np.ndarray) -> np.ndarray:
        """Integrate one step of observations ``(N, 12)`` (float64, as checked by the controller)
        and return what the policy reads: a copy with ``e`` replaced by ``e + I`` (float32)."""
        e = obs[:, E_POS]
        k = self.settings
        near = _length(e) <= k.radius_m
        if k.speed_m_s is not None:  # and at rest: nothing winds up on the way in
            near &= _length(obs[:, BODY_VEL]) <= k.speed_m_s
        self.value += np.where(near[:, None], e * (k.gain_per_s * self.dt), 0.0)
        np.clip(self.value, -k.limit_m, k.limit_m, out=self.value)
        shifted = obs.astype(np.float32)
        shifted[:, E_POS] = (e + self.value).astype(np.float32)
        return shifted
