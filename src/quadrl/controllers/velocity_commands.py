"""The cascade's velocity commands (paper 3.1): a policy acts in velocity setpoints, and
:func:`velocity_to_motors` turns them into motor commands through the velocity PID. It is the one
path from a velocity action to the motors: the training environments
(:class:`quadrl.envs.wrappers.VelocityCommandVectorEnv` and ``VelocityCommandEnv``) and the
evaluated cascade (:class:`quadrl.controllers.learned.LearnedController`) both call it, so
training and evaluation cannot drift apart (tests/test_velocity_commands.py).

Action (4 float32 in [-1, 1]): world-frame velocity setpoints ``v_x, v_y, v_z`` scaled by 1 m/s
and a yaw-rate setpoint scaled by 1 rad/s [chosen, SPEC 3: the amplitudes of the velocity PID's
tuning pulses]. Out-of-range actions are clipped; NaN raises ``ValueError``.
"""

from __future__ import annotations

import numpy as np

from quadrl._checks import check_finite
from quadrl.controllers.base import Targets
from quadrl.controllers.pose_pid import VelocityPID

VELOCITY_SCALE_M_S = 1.0  # [chosen, SPEC 3]
YAW_RATE_SCALE_RAD_S = 1.0  # [chosen, SPEC 3]
VELOCITY = slice(0, 3)
"""The action's world-frame velocity setpoints ``v_x, v_y, v_z``."""
YAW_RATE = 3
"""The action's yaw-rate setpoint."""


def as_actions(action, shape: tuple[int, ...], *, exact: bool = True) -> np.ndarray:
    """``action`` as a float array of ``shape`` (``exact=False``: any array of as many numbers),
    or ``ValueError`` saying what is allowed: a string or a ragged list says so instead of
    failing inside NumPy."""
    allowed = f"shape {shape} (v_x, v_y, v_z, yaw rate in [-1, 1])"
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be numbers of {allowed}, got {type(action).__name__}") from None
    if array.shape != shape and (exact or array.size != int(np.prod(shape))):
        raise ValueError(f"action must have {allowed}, got shape {array.shape}")
    return array.reshape(shape)


def velocity_setpoints(action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized actions ``(N, 4)`` -> (velocity setpoints ``(N, 3)`` m/s, yaw rate ``(N,)`` rad/s)."""
    action = np.asarray(action, dtype=np.float64)
    if action.ndim != 2 or action.shape[1] != 4:
        raise ValueError(f"actions must have shape (N, 4) (v_x, v_y, v_z, yaw rate in [-1, 1]), got {action.shape}")
    check_finite("action", action)
    action = np.clip(action, -1.0, 1.0)
    return action[:, VELOCITY] * VELOCITY_SCALE_M_S, action[:, YAW_RATE] * YAW_RATE_SCALE_RAD_S


def velocity_to_motors(pid: VelocityPID, obs: np.ndarray, action: np.ndarray, targets: Targets) -> np.ndarray:
    """Normalized velocity actions ``(N, 4)`` -> motor actions ``(N, 4)``: the setpoints of
    :func:`velocity_setpoints`, tracked by ``pid`` (reset for these ``N`` vehicles) from the
    observations ``obs`` ``(N, 12)`` it reads."""
    velocity, yaw_rate = velocity_setpoints(action)
    return pid.track(obs, velocity, yaw_rate, targets)
