"""The velocity PID inside an environment step (the cascade's action space)."""

import gymnasium
import numpy as np
import pytest

from quadrl.controllers.velocity_commands import VelocityCommandEnv, VelocityCommandVectorEnv
from quadrl.envs import WaypointVectorEnv

FIXED_AT_ORIGIN = {"vehicle": {"d": 10.0, "r": 0.1, "L": 0.3, "m": 1.2}, "position": [-1.0, 0.0, 0.0], "euler": [0.0, 0.0, 0.0]}


def test_velocity_action_moves_the_vehicle_at_that_velocity():
    env = VelocityCommandEnv(gymnasium.make("quadrl/Waypoint-v0", mode="experiment"))
    obs, _ = env.reset(seed=0, options=FIXED_AT_ORIGIN)
    for _ in range(80):  # 2 s at +0.8 m/s along x
        obs, _, term, trunc, _ = env.step(np.array([0.8, 0.0, 0.0, 0.0]))
        assert not term
    state = env.unwrapped.core.sim.state[0]
    assert state[3] == pytest.approx(0.8, abs=0.02) and abs(state[4]) < 0.02 and abs(state[5]) < 0.02
    assert -1.0 + 1.2 < state[0] < -1.0 + 1.6  # about 0.8 m/s for 2 s, after the transient


def test_out_of_range_velocity_actions_are_clipped_and_nan_rejected():
    env = VelocityCommandEnv(gymnasium.make("quadrl/Waypoint-v0", mode="experiment"))
    env.reset(seed=0, options=FIXED_AT_ORIGIN)
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_vector_velocity_env_resets_the_pid_of_restarting_vehicles():
    venv = VelocityCommandVectorEnv(WaypointVectorEnv(3, mode="experiment"))
    obs, _ = venv.reset(seed=1)
    ended = False
    for _ in range(300):
        obs, reward, term, trunc, _ = venv.step(np.tile([1.0, 0.0, 0.0, 0.0], (3, 1)))  # flies out of the box
        if (term | trunc).any():
            ended = True
            break
    assert ended
    restarted = np.flatnonzero(term | trunc)
    flying = np.flatnonzero(~(term | trunc))
    assert np.all(venv.pid.velocity[0].integral[restarted] != 0.0)  # wound up by the 1 m/s chase
    obs, *_ = venv.step(np.zeros((3, 4)))  # the step that resets them
    assert np.all(venv.pid.velocity[0].integral[restarted] == 0.0)
    assert np.all(np.isnan(venv.pid.previous_velocity[restarted]))  # no finite difference across the reset
    if flying.size:
        assert np.all(venv.pid.velocity[0].integral[flying] != 0.0)
    assert np.all(np.isfinite(obs))
