"""Environment wrappers that change what a policy acts in, not the task.

:class:`VelocityCommandVectorEnv` and :class:`VelocityCommandEnv` change what a policy acts in:
velocity setpoints, which the velocity PID turns into motor commands inside the step (the
cascade of paper 3.1) with :func:`quadrl.controllers.velocity_commands.velocity_to_motors`, the
function the evaluated cascade controller calls; the task, reward and disturbances stay the
motor-level environment's.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from quadrl.controllers.base import Targets
from quadrl.controllers.gains import PIDGains
from quadrl.controllers.pose_pid import VelocityPID
from quadrl.controllers.velocity_commands import as_actions, velocity_to_motors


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
        actions = as_actions(actions, (self.num_envs, 4), exact=False)
        targets = Targets(self.core.target_position.copy(), self.core.target_yaw.copy(), np.zeros(self.num_envs, bool))
        obs = self._obs
        if self._restart.any():
            # These vehicles reset at this step and ignore their action: their last observation
            # (possibly the non-finite one that ended the episode) must not reach the PID.
            obs = np.where(self._restart[:, None], 0.0, obs)
        motors = velocity_to_motors(self.pid, obs, actions, targets)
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
        targets = Targets(self.core.target_position.copy(), self.core.target_yaw.copy(), np.zeros(1, bool))
        motors = velocity_to_motors(self.pid, self._obs[None], action[None], targets)[0]
        obs, reward, terminated, truncated, info = self.env.step(motors)
        self._obs = obs
        return obs, reward, terminated, truncated, info
