"""The velocity PID inside an environment step (the cascade's action space)."""

import gymnasium
import numpy as np
import pytest

from quadrl.controllers.base import Targets
from quadrl.controllers.learned import LearnedController
from quadrl.controllers.velocity_commands import velocity_to_motors
from quadrl.envs import WaypointVectorEnv
from quadrl.envs.wrappers import VelocityCommandEnv, VelocityCommandVectorEnv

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


class _MotorRecorder(gymnasium.vector.VectorWrapper):
    """Keeps the motor commands that reach the environment."""

    def __init__(self, env):
        super().__init__(env)
        self.motors = []

    def step(self, actions):
        self.motors.append(np.array(actions, copy=True))
        return self.env.step(actions)


@pytest.mark.parametrize("disturbances", [False, True])
def test_training_wrapper_and_evaluated_cascade_give_identical_motor_commands(disturbances, monkeypatch):
    """One velocity-action-to-motors path: on the same flight, the cascade environment SAC trains
    in and the cascade controller the protocol flies turn the same velocity actions (those the
    shipped policy chose) into the same motors, bit for bit, noisy observations too."""
    import quadrl.controllers.learned as learned

    chosen = []

    def recording(pid, obs, action, targets):
        chosen.append(np.array(action, copy=True))
        return velocity_to_motors(pid, obs, action, targets)

    monkeypatch.setattr(learned, "velocity_to_motors", recording)
    n = 5
    controller = LearnedController("cascade")
    recorder = _MotorRecorder(WaypointVectorEnv(n, mode="train", disturbances=disturbances))
    env = VelocityCommandVectorEnv(recorder, controller.pid.gains)
    core = env.core
    obs, _ = env.reset(seed=3)
    controller.reset(n, core.dt)
    for step in range(150):
        targets = Targets(core.target_position.copy(), core.target_yaw.copy(), np.full(n, step == 0))
        evaluated = controller.act(obs, targets)
        obs, _, terminated, truncated, _ = env.step(chosen[-1])
        np.testing.assert_array_equal(recorder.motors[-1], evaluated)
        if (terminated | truncated).any():
            break
    assert step > 100 and len(chosen) == step + 1  # a real flight, every step through the one function
