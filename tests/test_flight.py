"""The one flight loop (quadrl.envs.flight.fly_once) that the protocol, the pose PID's tuning
fitness and the training runs' test flights share: each vehicle flies once, ends at its first
termination or truncation, then coasts on zeros without touching the others."""

import numpy as np
import pytest

from quadrl.envs.flight import fly_once
from quadrl.envs.gym_envs import make_vector_env

WEIGHTS = np.random.default_rng(3).normal(scale=0.6, size=(12, 4))


def policy(obs):
    """A row-by-row map that crashes some vehicles early and flies others to the time limit."""
    return np.tanh(obs @ WEIGHTS - 0.1)


def reference_end_steps(seed, n):
    """Each vehicle's first episode end in a plain loop over an autoresetting environment."""
    env = make_vector_env("waypoint", n)
    obs, _ = env.reset(seed=seed)
    end = np.zeros(n, np.int64)
    step = 0
    while (end == 0).any():
        obs, _, term, trunc, _ = env.step(policy(obs))
        step += 1
        end[(end == 0) & (term | trunc)] = step
    return end


@pytest.mark.parametrize("autoreset", [False, True])
def test_every_vehicle_ends_once_at_its_first_episode_end(autoreset):
    n, seed = 12, 5
    env = make_vector_env("waypoint", n, autoreset=autoreset)
    seen_after_end, ended_count = [], np.zeros(n, np.int64)
    ended_so_far = np.zeros(n, bool)

    def act(obs, info):
        seen_after_end.append(obs[ended_so_far].copy())
        return policy(obs)

    def on_step(flight):
        ended_count[flight.ended] += 1
        assert not (flight.ended & ~flight.flying).any()
        ended_so_far[flight.ended] = True

    end = fly_once(env, act, seed=seed, on_step=on_step)
    assert (ended_count == 1).all()
    np.testing.assert_array_equal(end, reference_end_steps(seed, n))
    assert 1 < len(set(end.tolist())), "the policy must end flights at different steps for this test to mean anything"
    assert all((rows == 0).all() for rows in seen_after_end), "an ended vehicle shows the controller zeros"


def test_a_vehicle_flies_the_same_alone_and_in_a_batch():
    n, seed = 6, 11
    finals = {}

    def final_obs(env, i_offset):
        out = {}

        def on_step(flight):
            for i in np.flatnonzero(flight.ended):
                out[i + i_offset] = flight.obs[i].copy()
        fly_once(env, lambda obs, info: policy(obs), seed=seed + i_offset, on_step=on_step)
        return out

    finals = final_obs(make_vector_env("waypoint", n, autoreset=False), 0)
    for i in range(n):
        alone = final_obs(make_vector_env("waypoint", 1, autoreset=False), i)
        np.testing.assert_array_equal(alone[i], finals[i])
