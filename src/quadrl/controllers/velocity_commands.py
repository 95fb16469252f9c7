"""Velocity-command environments: the velocity PID inside the environment step, so that a policy
acts in velocity setpoints (the cascade controller of paper 3.1) while the task, reward and
disturbances stay the motor-level environment's.

Action (4 float32 in [-1, 1]): world-frame velocity setpoints ``v_x, v_y, v_z`` scaled by 1 m/s
and a yaw-rate setpoint scaled by 1 rad/s [chosen, SPEC 3: the amplitudes of the velocity PID's
tuning pulses]. Out-of-range actions are clipped; NaN raises ``ValueError``.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from quadrl._checks import check_finite
from quadrl.controllers.base import Targets
from quadrl.controllers.gains import PIDGains
from quadrl.controllers.pose_pid import VelocityPID

VELOCITY_SCALE_M_S = 1.0  # [chosen, SPEC 3]
YAW_RATE_SCALE_RAD_S = 1.0  # [chosen, SPEC 3]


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
    return action[:, :3] * VELOCITY_SCALE_M_S, action[:, 3] * YAW_RATE_SCALE_RAD_S


class VelocityCommandVectorEnv(gymnasium.vector.VectorWrapper):
    """A quadrl vector environment driven by velocity setpoints through the velocity PID.

    The PID reads the same observation the policy sees (noisy when disturbances are on) and is
    reset for each vehicle that starts a new episode.
    """

    def __init__(self, env, gains: PIDGains | str | None = None):
        super().__init__(env)
        self.pid = VelocityPID(gains)
        self.core = env.unwrapped.core if hasattr(env, "unwrapped") else env.core
        self._obs: np.ndarray | None = None
        self._restart = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.pid.reset(self.num_envs, self.core.dt)
        self._obs = obs
        self._restart[:] = False
        return obs, info

    def step(self, actions):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        velocity, yaw_rate = velocity_setpoints(as_actions(actions, (self.num_envs, 4), exact=False))
        targets = Targets(self.core.target_position.copy(), self.core.target_yaw.copy(), np.zeros(self.num_envs, bool))
        obs = self._obs
        if self._restart.any():
            # These vehicles reset at this step and ignore their action: their last observation
            # (possibly the non-finite one that ended the episode) must not reach the PID.
            obs = np.where(self._restart[:, None], 0.0, obs)
        motors = self.pid.track(obs, velocity, yaw_rate, targets)
        obs, reward, terminated, truncated, info = self.env.step(motors)
        if self._restart.any():
            # NEXT_STEP autoreset: this step reset them, so their PID starts afresh from the
            # first observation of the new episode.
            self.pid.reset_vehicles(np.flatnonzero(self._restart))
        self._obs = obs
        self._restart = terminated | truncated
        return obs, reward, terminated, truncated, info


class VelocityCommandEnv(gymnasium.Wrapper):
    """A single quadrl environment driven by velocity setpoints through the velocity PID."""

    def __init__(self, env, gains: PIDGains | str | None = None):
        super().__init__(env)
        self.pid = VelocityPID(gains)
        self.core = env.unwrapped.core
        self._obs: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.pid.reset(1, self.core.dt)
        self._obs = obs
        return obs, info

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        action = as_actions(action, (4,))
        velocity, yaw_rate = velocity_setpoints(action[None])
        targets = Targets(self.core.target_position.copy(), self.core.target_yaw.copy(), np.zeros(1, bool))
        motors = self.pid.track(self._obs[None], velocity, yaw_rate, targets)[0]
        obs, reward, terminated, truncated, info = self.env.step(motors)
        self._obs = obs
        return obs, reward, terminated, truncated, info
