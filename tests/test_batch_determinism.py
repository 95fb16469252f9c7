"""A learned controller's action for a vehicle does not depend on the batch it flies in: random and
recorded observations give bitwise identical actions per row at every batch size, for every
shipped policy; and the blocked inference equals what batch 128 gave before it."""

import numpy as np
import pytest
import torch

from quadrl.controllers.base import Targets
from quadrl.controllers.learned import PAPER_LEARNED, LearnedController, blocked_deterministic
from quadrl.rl.train import make_env

SIZES = (1, 2, 3, 5, 7, 64, 127, 128, 129, 300)
ROWS = max(SIZES)


def _targets(n: int, rng) -> Targets:
    return Targets(rng.uniform(-1, 1, (n, 3)), rng.uniform(-np.pi, np.pi, n), np.ones(n, dtype=bool))


def _random_observations(rng) -> np.ndarray:
    scale = rng.uniform(0.05, 3.0, (1, 12))
    obs = rng.normal(size=(ROWS, 12)) * scale
    obs[:10] = 0.0  # hover at the target
    obs[10:20] *= 1e-6
    return obs


def _recorded_observations(name: str) -> np.ndarray:
    """What vehicles of the waypoint experiment observed while this policy flew them."""
    controller = LearnedController(name)
    env = make_env("fully-learned" if name == "cascade" else name, ROWS, mode="experiment")
    obs, _ = env.reset(seed=11)
    controller.reset(ROWS, 1 / 40)
    seen = [obs]
    rng = np.random.default_rng(3)
    for step in range(60):
        obs, *_ = env.step(controller.act(obs, _targets(ROWS, rng)) if name != "cascade" else rng.uniform(-1, 1, (ROWS, 4)))
        if step % 20 == 19:
            seen.append(obs)
    mixed = np.concatenate(seen)
    return mixed[rng.permutation(len(mixed))[:ROWS]]


def _act(controller: LearnedController, obs: np.ndarray, targets: Targets) -> np.ndarray:
    controller.reset(len(obs), 1 / 40)
    return controller.act(obs, targets)


@pytest.mark.parametrize("name", PAPER_LEARNED)
@pytest.mark.parametrize("source", ["random", "recorded"])
def test_every_batch_size_gives_the_same_bits(name, source):
    rng = np.random.default_rng(0)
    obs = _random_observations(rng) if source == "random" else _recorded_observations(name)
    targets = _targets(ROWS, rng)
    controller = LearnedController(name)
    reference = _act(controller, obs, targets)
    for n in SIZES:
        part = Targets(*(t[:n] for t in targets))
        np.testing.assert_array_equal(_act(controller, obs[:n], part), reference[:n], err_msg=f"{name}, batch {n}")
        # a row's action does not depend on where in the batch it sits either
        if n > 1:
            shifted = np.roll(obs[:n], 1, axis=0)
            got = _act(controller, shifted, Targets(*(np.roll(t[:n], 1, axis=0) for t in targets)))
            np.testing.assert_array_equal(got[1:], reference[: n - 1], err_msg=f"{name}, batch {n}, shifted by one row")


@pytest.mark.parametrize("name", PAPER_LEARNED)
def test_blocked_inference_equals_the_batch_of_128_and_any_thread_count(name):
    """The experiments were run at batch 128, one block: the actions (and every published
    number) are those of before the blocks; and the thread count of the process changes
    nothing."""
    actor = LearnedController(name).actor
    obs = _random_observations(np.random.default_rng(1))[:128]
    with torch.no_grad():
        before = actor.deterministic(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    np.testing.assert_array_equal(blocked_deterministic(actor, obs), before)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        np.testing.assert_array_equal(blocked_deterministic(actor, obs), before)
    finally:
        torch.set_num_threads(threads)


def test_unblocked_inference_does_depend_on_the_batch_size():
    """Why the blocks exist (if this stops failing on some machine, the blocks cost only time)."""
    actor = LearnedController("fully-learned").actor
    obs = torch.as_tensor(_random_observations(np.random.default_rng(2)), dtype=torch.float32)
    with torch.no_grad():
        full = actor.deterministic(obs)
        moved = max(float((actor.deterministic(obs[:n]) - full[:n]).abs().max()) for n in (1, 2, 3, 5, 7))
    if moved == 0.0:
        pytest.skip("this CPU's kernels give the same bits at every row count even without blocks")
    assert moved < 1e-5


def test_act_checks_what_it_is_given():
    controller = LearnedController("fully-learned")
    controller.reset(3, 1 / 40)
    targets = _targets(3, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"batch of 2 observations after reset\(3, dt\)"):
        controller.act(np.zeros((2, 12)), targets)
    with pytest.raises(ValueError, match=r"shape \(N, 12\).*\(3, 11\)"):
        controller.act(np.zeros((3, 11)), targets)
    bad = np.zeros((3, 12))
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match=r"observation \[1, 4\] = .*nan.* is not finite"):
        controller.act(bad, targets)
    with pytest.raises(ValueError, match="must be numbers"):
        controller.act("abc", targets)
