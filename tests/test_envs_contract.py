"""Contract tests: third-party checkers, seeding, single vs vector equality, autoreset."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from quadrl.envs import ENV_IDS

ENV_KWARGS = [
    ("quadrl/Waypoint-v0", {}),
    ("quadrl/Waypoint-v0", {"mode": "experiment", "disturbances": True}),
    ("quadrl/PayloadCourse-v0", {}),
    ("quadrl/PayloadCourse-v0", {"disturbances": False}),
]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    env = gymnasium.make(env_id)
    gym_check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    sb3_check_env(gymnasium.make(env_id), warn=True)


def test_constructor_spelling():
    env = gymnasium.make("quadrl/Waypoint-v0", mode="experiment", disturbances=False)
    assert env.unwrapped.core.config.control_hz == 40.0
    assert env.unwrapped.core.task.max_steps == 500
    env = gymnasium.make("quadrl/Waypoint-v0")
    assert env.unwrapped.core.config.control_hz == 20.0
    assert env.unwrapped.core.task.max_steps == 1200
    assert env.unwrapped.core.config.vehicles == "training"


def test_sb3_sac_runs_on_waypoint():
    from stable_baselines3 import SAC

    env = gymnasium.make("quadrl/Waypoint-v0")
    model = SAC("MlpPolicy", env, learning_starts=100, batch_size=64, policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")
    model.learn(total_timesteps=300)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)


def _rollout_single(env_id, kwargs, seed, actions):
    env = gymnasium.make(env_id, **kwargs)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            obs, _ = env.reset()
            out.append(obs)
    return np.array(out), np.array(rewards)


@pytest.mark.parametrize("env_id,kwargs", ENV_KWARGS)
def test_seeded_determinism(env_id, kwargs, rng):
    actions = rng.uniform(-0.3, 0.3, (200, 4))
    a_obs, a_rew = _rollout_single(env_id, kwargs, 7, actions)
    b_obs, b_rew = _rollout_single(env_id, kwargs, 7, actions)
    c_obs, _ = _rollout_single(env_id, kwargs, 8, actions)
    np.testing.assert_array_equal(a_obs, b_obs)
    np.testing.assert_array_equal(a_rew, b_rew)
    assert not np.array_equal(a_obs[0], c_obs[0])


@pytest.mark.parametrize("env_id,kwargs", ENV_KWARGS)
def test_single_equals_vector(env_id, kwargs, rng):
    """Vehicle i of the vector env seeded s flies what the single env seeded s + i flies,
    through several autoresets (NEXT_STEP: the vector env resets one step later)."""
    n, steps, seed = 3, 160, 11
    actions = rng.uniform(-0.4, 0.4, (steps, n, 4)).astype(np.float32)
    venv = gymnasium.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    obs, _ = venv.reset(seed=seed)
    vec_obs = [[obs[i]] for i in range(n)]
    vec_rew = [[] for _ in range(n)]
    done = np.zeros(n, bool)
    resets = 0
    for t in range(steps):
        obs, rew, term, trunc, _ = venv.step(actions[t])
        for i in range(n):
            if done[i]:
                vec_obs[i].append(obs[i])  # the reset observation
                resets += 1
            else:
                vec_obs[i].append(obs[i])
                vec_rew[i].append(rew[i])
        done = term | trunc
    assert resets > 0, "the rollout should include autoresets"
    for i in range(n):
        env = gymnasium.make(env_id, **kwargs)
        o, _ = env.reset(seed=seed + i)
        single_obs, single_rew = [o], []
        pending_reset = False
        for t in range(steps):
            if pending_reset:
                o, _ = env.reset()
                single_obs.append(o)
                pending_reset = False
                continue
            o, r, term, trunc, _ = env.step(actions[t, i])
            single_obs.append(o)
            single_rew.append(r)
            pending_reset = term or trunc
        np.testing.assert_array_equal(np.array(vec_obs[i]), np.array(single_obs))
        np.testing.assert_allclose(np.array(vec_rew[i]), np.array(single_rew), rtol=0, atol=0)


def test_vector_autoreset_next_step():
    venv = gymnasium.make_vec("quadrl/Waypoint-v0", num_envs=2, vectorization_mode="vector_entry_point", mode="experiment")
    venv.reset(seed=0, options={"vehicle": {"d": 10.0, "r": 0.1, "L": 0.3, "m": 1.2}, "position": [1.9, 0.0, 0.0], "euler": [0.0, 0.0, 0.0]})
    full_thrust = np.ones((2, 4))
    for _ in range(200):
        obs, rew, term, trunc, info = venv.step(full_thrust)
        if term.any():
            break
    assert term.all() and np.all(rew == -80.0)
    assert np.all(info["failure"] == 1)
    obs, rew, term, trunc, info = venv.step(full_thrust)
    assert np.all(rew == 0.0) and not term.any() and not trunc.any()
    assert np.all(np.linalg.norm(obs[:, :3], axis=1) <= 1.0 + 1e-6)  # a fresh start in the 1 m ball
    assert np.all(info["time"] == 0.0)
