"""Training episodes without the motor allocation (``AdaptiveConfig.allocation_dropout``): the
vehicles it picks fly the actor's own commands with healthy estimates, the draws are a stream of
their own, and a resumed run goes on with the same picks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from quadrl.rl import state_tree
from quadrl.rl.adaptive import AdaptiveConfig, AdaptiveTrainingEnv, Range

FAULTY = AdaptiveConfig(history=3, leg_s=1.0, ranges={"motor_fault": Range(0.3, 0.6, 1.0)},
                        motor_allocation={"gain_per_s": 2.0}, allocation_input=True)
LEANING = np.array([0.3, 0.0, 0.0, 0.0])
"""Commands that ask motor 1 for more than the others: an allocation in the loop lowers its estimate."""


def _fly(env: AdaptiveTrainingEnv, steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        rows, *_ = env.step(np.clip(rng.normal(0.0, 0.05, (env.num_envs, 4)) + LEANING, -1, 1))
    return rows


@pytest.mark.parametrize("config, message", [
    (dict(allocation_dropout=0.5), "allocation_dropout = 0.5 is a share of episodes without the motor allocation; give motor_allocation"),
    (dict(allocation_dropout=1.5, motor_allocation={}), r"allocation_dropout = 1.5 must be a number in \[0, 1\]"),
    (dict(allocation_dropout=True, motor_allocation={}), r"allocation_dropout = True must be a number in \[0, 1\]"),
])
def test_a_bad_dropout_is_one_line(config, message):
    with pytest.raises(ValueError, match=message):
        AdaptiveConfig(**config)


def test_a_vehicle_sitting_out_flies_the_actors_commands_with_healthy_estimates():
    out = AdaptiveTrainingEnv(6, replace(FAULTY, allocation_dropout=1.0))
    out.reset(seed=3)
    assert all(s.all() for s in out.sitting_out)
    sent = []
    for part, _ in out.parts:  # what the motors are sent, as the simulator gets it
        step = part.step
        part.step = lambda actions, step=step: (sent.append(np.array(actions)), step(actions))[1]
    rng = np.random.default_rng(0)
    for _ in range(100):
        actions = np.clip(rng.normal(0.0, 0.05, (6, 4)) + LEANING, -1, 1)
        rows, *_ = out.step(actions)
        np.testing.assert_array_equal(np.concatenate(sent[-2:]), actions.astype(np.float32))
        np.testing.assert_array_equal(rows[:, -4:], 0.0)
    assert all(s.all() for s in out.sitting_out)  # the restarted vehicles sit out again
    flying = AdaptiveTrainingEnv(6, FAULTY)
    flying.reset(seed=3)
    assert not any(s.any() for s in flying.sitting_out)
    assert np.abs(_fly(flying, 100)[:, -4:]).max() > 0.05  # with the allocation the same flights move it


def test_the_dropout_draws_leave_the_episodes_as_they_were():
    plain, out = AdaptiveTrainingEnv(8, FAULTY), AdaptiveTrainingEnv(8, replace(FAULTY, allocation_dropout=0.5))
    plain.reset(seed=5)
    out.reset(seed=5)
    np.testing.assert_array_equal(plain.privileged, out.privileged)


def test_about_the_share_sits_out_and_each_episode_draws_again():
    env = AdaptiveTrainingEnv(400, replace(FAULTY, allocation_dropout=0.25))
    env.reset(seed=1)
    first = np.concatenate(env.sitting_out)
    assert 0.18 < first.mean() < 0.32
    again = AdaptiveTrainingEnv(400, replace(FAULTY, allocation_dropout=0.25))
    again.reset(seed=1)
    np.testing.assert_array_equal(np.concatenate(again.sitting_out), first)
    _fly(env, 45)  # most of these leaning flights have crashed and restarted by now
    assert (np.concatenate(env.sitting_out) != first).any()


def test_a_resumed_environment_keeps_who_sits_out():
    config = replace(FAULTY, allocation_dropout=0.5)
    run = AdaptiveTrainingEnv(6, config)
    run.reset(seed=4)
    _fly(run, 120)
    fresh = AdaptiveTrainingEnv(6, config)
    fresh.reset(seed=9)
    restored = state_tree.restore(fresh, state_tree.capture(run))
    for _ in range(120):
        a, b = _fly(run, 1, seed=2), _fly(restored, 1, seed=2)
        np.testing.assert_array_equal(a, b)
    for s, t in zip(run.sitting_out, restored.sitting_out):
        np.testing.assert_array_equal(s, t)
