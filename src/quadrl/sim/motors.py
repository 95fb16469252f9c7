"""Motor commands: the normalized-action mapping, motor saturation and the motor-delay filter.

Small pieces that an environment composes: ``policy action -> normalized_to_rpm -> MotorDelay
(experiments only) -> Simulator.step`` (which saturates).
"""

from __future__ import annotations

import numpy as np

from quadrl._checks import check_finite
from quadrl.sim.vehicle import HOVER_RPM_FIXED, MAX_RPM

MOTOR_DELAY_BLEND = 0.5
"""Weight of the new command in the motor-delay filter [paper 4.2, Eq. exp_policy]."""

MOTOR_DELAY_REFERENCE_HZ = 40.0
"""Control rate at which the paper states the motor delay [paper 4.2]: at another rate the
filter keeps its time constant, ``beta_hz = beta ** (40 / hz)`` [SPEC 10]."""


def motor_delay_memory(beta, control_hz: float):
    """The filter's memory weight ``beta`` (SPEC 10; the paper's 0.5 at 40 Hz) at ``control_hz``,
    with the same time constant: ``beta ** (40 / control_hz)`` (element-wise for arrays)."""
    beta = np.asarray(beta, dtype=np.float64)
    if control_hz == MOTOR_DELAY_REFERENCE_HZ:
        return beta  # exactly the paper's filter, bit for bit
    return beta ** (MOTOR_DELAY_REFERENCE_HZ / control_hz)


def saturate_rpm(rpm: np.ndarray, cap=MAX_RPM) -> np.ndarray:
    """Motor saturation [paper 4]: rotor speeds clipped to ``[0, cap]`` (a new array); ``cap`` is
    the paper's 10646 RPM or, per vehicle (``(N, 1)``), the ``rpm_max`` effect of SPEC 10."""
    return np.clip(rpm, 0.0, cap)


def normalized_to_rpm(action: np.ndarray) -> np.ndarray:
    """Normalized motor actions in [-1, 1] to RPM: ``Omega = 5323 (1 + a)`` [chosen, SPEC 1].

    Out-of-range finite actions are clipped to [-1, 1] (motor saturation); a non-finite action
    raises ``ValueError``.
    """
    action = np.asarray(action, dtype=np.float64)
    check_finite("action", action)
    return HOVER_RPM_FIXED * (1.0 + np.clip(action, -1.0, 1.0))


def rpm_to_normalized(rpm: np.ndarray) -> np.ndarray:
    """Inverse of :func:`normalized_to_rpm` (no clipping)."""
    return np.asarray(rpm, dtype=np.float64) / HOVER_RPM_FIXED - 1.0


class MotorDelay:
    """Motor delay as an exponential filter on commanded speeds [SPEC 4]:
    ``Omega_bar_t = 0.5 Omega_t + 0.5 Omega_bar_(t-1)``, one filter per motor of ``N`` vehicles.
    ``blend`` (the weight of the new command, ``1 - beta`` in SPEC 10) may be one value or one
    per vehicle ``(N,)``; 1 means no delay.

    :meth:`reset` sets the filter memory of some vehicles (an environment resets it to each
    vehicle's own hover speed [chosen]: the motors were spinning before the episode began).
    """

    def __init__(self, n: int, blend=MOTOR_DELAY_BLEND):
        blend_arr = np.asarray(blend, dtype=np.float64)
        if blend_arr.shape not in ((), (n,)) or not np.all((blend_arr > 0.0) & (blend_arr <= 1.0)):
            raise ValueError(f"motor delay blend = {blend!r} must be in (0, 1], one value or one per vehicle ({n},)")
        self.blend = blend if blend_arr.shape == () else blend_arr[:, None].copy()
        self.memory = np.zeros((n, 4))

    def reset(self, index, rpm) -> None:
        self.memory[index] = rpm

    def __call__(self, rpm: np.ndarray) -> np.ndarray:
        self.memory *= 1.0 - self.blend
        self.memory += self.blend * rpm
        return self.memory.copy()
