"""The motor allocation's estimates as an input of the adaptive actor (``allocation_input``,
:mod:`quadrl.policy.history`'s last four columns): the row, its mirror image, the training
environment, the warm start that widens a file without them, and the files that ask for them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from quadrl.policy.allocation import AllocationSettings, MotorAllocation
from quadrl.policy.file import load_policy, save_policy, shipped_policy_path
from quadrl.policy.history import DEFICIT_WIDTH, HistoryWindow, input_width
from quadrl.policy.inputs import ActorInputs
from quadrl.policy.symmetry import ACTION_SOURCE, DIAGONAL_ACTION_SOURCE, mirror_table
from quadrl.rl.adaptive import AdaptiveConfig, AdaptiveTrainingEnv, Range
from quadrl.rl.sac import PRESETS, SACConfig
from quadrl.rl.train import TrainConfig, train, warm_start_actor

SHORT = AdaptiveConfig(history=3, leg_s=1.0)
TINY = SACConfig(preset="test", episodes=2, num_envs=4, hidden=(32, 32), buffer_size=20_000, initial_random_steps=200,
                 batch_size=64, gradient_steps_per_episode=8, actor_lr=3e-4)
WITH_INPUT = replace(SHORT, motor_allocation={"band": 0.05}, allocation_input=True)


def test_the_deficits_end_the_row():
    window = HistoryWindow(2, 3, 1 / 40)
    obs = np.arange(24, dtype=np.float32).reshape(2, 12)
    window.reset(np.arange(2), obs)
    estimates = np.array([[1.0, 0.5, 1.0, 1.0], [0.25, 1.0, 1.0, 0.75]])
    rows = window.inputs(obs, estimates)
    assert rows.shape == (2, input_width(3, True)) == (2, input_width(3) + DEFICIT_WIDTH)
    np.testing.assert_array_equal(rows[:, : input_width(3)], window.inputs(obs))
    np.testing.assert_array_equal(rows[:, -4:], np.float32([[0.0, 0.5, 0.0, 0.0], [0.75, 0.0, 0.0, 0.25]]))


@pytest.mark.parametrize("element, motors", [("half-turn", ACTION_SOURCE), ("diagonal", DIAGONAL_ACTION_SOURCE)])
def test_the_deficits_mirror_as_the_motors(element, motors):
    plain_source, plain_sign = mirror_table(3, element)
    source, sign = mirror_table(3, element, deficits=True)
    width = input_width(3)
    np.testing.assert_array_equal(source[:width], plain_source)
    np.testing.assert_array_equal(sign[:width], plain_sign)
    np.testing.assert_array_equal(source[width:], width + motors)
    np.testing.assert_array_equal(sign[width:], np.ones(4, np.float32))


def test_actor_inputs_read_the_allocation_before_it_rescales():
    allocation = MotorAllocation(2, 1 / 40, AllocationSettings())
    allocation.estimate[1] = [1.0, 0.6, 1.0, 1.0]
    inputs = ActorInputs(2, 1 / 40, history=2, integral=False, allocation=allocation)
    rows = inputs.rows(np.zeros((2, 12)))
    np.testing.assert_array_equal(rows[:, -4:], np.float32([[0, 0, 0, 0], [0, 0.4, 0, 0]]))
    with pytest.raises(ValueError, match="an input of the adaptive controller's window"):
        ActorInputs(2, 1 / 40, history=None, integral=False, allocation=allocation)


@pytest.mark.parametrize("config, message", [
    (dict(allocation_input=True), "allocation_input = true reads the motor allocation's estimates; give motor_allocation"),
    (dict(allocation_input=1, motor_allocation={}), "allocation_input = 1 must be true or false"),
])
def test_a_bad_allocation_input_is_one_line(config, message):
    with pytest.raises(ValueError, match=message):
        AdaptiveConfig(**config)


def test_the_training_rows_end_with_the_estimates_the_next_step_acts_on():
    faulty = replace(WITH_INPUT, ranges={"motor_fault": Range(0.3, 0.6, 1.0)}, motor_allocation={"gain_per_s": 2.0})
    env = AdaptiveTrainingEnv(6, faulty)
    rows, _ = env.reset(seed=3)
    assert rows.shape == (6, input_width(3, True))
    np.testing.assert_array_equal(rows[:, -4:], 0.0)  # every flight starts healthy
    rng = np.random.default_rng(0)
    moved = False
    for _ in range(200):
        rows, *_ = env.step(np.clip(rng.normal(0.0, 0.05, (6, 4)) + np.array([0.3, 0.0, 0.0, 0.0]), -1, 1))
        estimates = np.concatenate([a.estimate for a in env.allocations])
        np.testing.assert_array_equal(rows[:, -4:], (1.0 - estimates).astype(np.float32))
        moved |= bool((estimates < 0.9).any())
    assert moved


def test_a_widened_warm_start_flies_as_the_file_it_began_from(tmp_path):
    """A shipped file without the deficit columns, widened for a run that reads them: its new
    columns weigh zero, so the same flights end the same."""
    from quadrl import controllers
    from quadrl.eval.protocol import EvaluationConfig, evaluate
    from quadrl.policy.actor import Actor

    source = shipped_policy_path("adaptive")
    _, meta = load_policy(source, "adaptive")
    config = TrainConfig("adaptive", PRESETS["adaptive"], init_policy=str(source),
                         adaptive=AdaptiveConfig(motor_allocation=meta["motor_allocation"], allocation_input=True))
    tensors, record = warm_start_actor(config, config.adaptive.input_width)
    assert record["widened_by_deficits"] and tensors["body.0.weight"].shape[1] == input_width(meta["history"]) + DEFICIT_WIDTH
    assert torch.equal(tensors["body.0.weight"][:, -DEFICIT_WIDTH:], torch.zeros(256, DEFICIT_WIDTH))
    actor = Actor(config.adaptive.input_width, 4, tuple(meta["hidden"]))
    actor.load_state_dict(tensors)
    kept = {k: v for k, v in meta.items() if k not in ("format", "version", "obs_dim", "act_dim")}
    widened = save_policy(tmp_path / "widened.safetensors", actor, {**kept, "allocation_input": True})
    flights = EvaluationConfig(task="payload", disturbances={"motor_fault": 0.4}, seed=3, successes=8, max_tests=8)
    before = evaluate(controllers.load("adaptive"), flights, progress=False).rows
    after = evaluate(controllers.load("adaptive", policy=widened), flights, progress=False).rows
    assert [r["success"] for r in after] == [r["success"] for r in before]
    np.testing.assert_allclose([r["completion_time"] for r in after], [r["completion_time"] for r in before])


def test_a_policy_trained_with_the_estimates_reads_them_in_flight(tmp_path):
    from quadrl import controllers
    from quadrl.deploy import export

    config = TrainConfig("adaptive", TINY, seed=1, test_every=2, checkpoint_every=2, adaptive=WITH_INPUT)
    state = train(config, tmp_path / "run", progress=False)
    path = tmp_path / "run" / "policy.safetensors"
    _, meta = load_policy(path, "adaptive")
    assert meta["allocation_input"] is True and meta["obs_dim"] == input_width(3, True)
    assert "agile_test_success" in state.metrics[-1]  # the test flights ran with the estimates
    c = controllers.load("adaptive", policy=path)
    c.reset(2, 1 / 40)
    c.allocation.estimate[0] = [1.0, 1.0, 0.5, 1.0]
    assert c.inputs.allocation is c.allocation  # the rows read the estimates the commands are re-scaled by
    np.testing.assert_array_equal(c.inputs.rows(np.zeros((2, 12)))[:, -4:], np.float32([[0, 0, 0.5, 0], [0, 0, 0, 0]]))
    assert np.isfinite(c.act(np.zeros((2, 12)), None)).all()
    with pytest.raises(ValueError, match="cannot be flown without its allocation"):
        controllers.load("adaptive", policy=path, allocation=False)
    with pytest.raises(ValueError, match="cannot be flown without its allocation"):
        export("adaptive", "onnx", tmp_path / "out.onnx", policy=path, allocation=False)


def _reading_the_deficits(tmp_path):
    """The shipped adaptive file widened by the deficit columns, with weights on them large enough
    that an export which read them wrong (or not at all) would act differently."""
    from quadrl.policy.actor import Actor

    tensors, meta = load_policy(shipped_policy_path("adaptive"), "adaptive")
    width = input_width(meta["history"])
    actor = Actor(width + DEFICIT_WIDTH, 4, tuple(meta["hidden"]))
    first = tensors["body.0.weight"]
    extra = torch.from_numpy(np.random.default_rng(7).normal(0.0, 0.3, (first.shape[0], DEFICIT_WIDTH)).astype(np.float32))
    actor.load_state_dict({**tensors, "body.0.weight": torch.cat([first, extra], dim=1)})
    kept = {k: v for k, v in meta.items() if k not in ("format", "version", "obs_dim", "act_dim")}
    return save_policy(tmp_path / "deficits.safetensors", actor, {**kept, "allocation_input": True})


def test_the_exports_feed_the_network_the_deficits_as_python(tmp_path):
    """ONNX and C read the deficits from the allocation state they carry, before this step's update,
    as the Python controller reads them: step by step over flights with one weak motor, from the
    same state (:func:`~quadrl.deploy.parity.shadow_window`), the actions within the adaptive
    exports' tolerance and the window's observations the same bits, while the estimates move."""
    import json
    import subprocess

    from quadrl.controllers.learned import LearnedController
    from quadrl.deploy import export
    from quadrl.deploy.c_export import CFLAGS, CPolicy, compile_shared
    from quadrl.deploy.onnx_export import WINDOW_KEY, OnnxController, onnx_metadata
    from quadrl.deploy.parity import c_window_step, onnx_window_step, record_flights, shadow_window

    path = _reading_the_deficits(tmp_path)
    reference = LearnedController("adaptive", path)
    flights = record_flights(reference, tests=8, task="payload", disturbances={"motor_fault": 0.4})
    n, dt = flights.obs.shape[1], 1 / 40
    onnx_file = export("adaptive", "onnx", tmp_path / "d.onnx", policy=path)[0]
    source, header = export("adaptive", "c", tmp_path / "d.c", policy=path)
    policy = CPolicy(compile_shared(source, tmp_path / "libd.so"))
    policy.reset(n)
    estimates = []
    step = c_window_step(policy)

    def watched(obs):
        out = step(obs)
        estimates.append(out[2][:, :4].min())
        return out
    c = shadow_window(reference, flights.obs, dt, watched)
    controller = OnnxController(onnx_file)
    controller.reset(n, dt)
    o = shadow_window(LearnedController("adaptive", path), flights.obs, dt, onnx_window_step(controller))
    for result in (c, o):
        assert result["same_observations"] and result["action"] <= 1e-5, result
    assert min(estimates) < 0.7  # the weak motor's deficit was large enough to matter
    window = json.loads(onnx_metadata(onnx_file)[WINDOW_KEY])
    assert window["allocation_input"] is True and window["input_size"] == input_width(window["history"], True)
    assert policy.input_size == input_width(window["history"], True)
    assert "1.0 - s->motor_efficiency[k]" in source.read_text()
    # the network needs the estimates: the file refuses a build without the allocation
    build = subprocess.run(["cc", *CFLAGS, "-DQUADRL_POLICY_NO_ALLOCATION", "-c", str(source), "-o", str(tmp_path / "x.o")],
                           capture_output=True, text=True)
    assert build.returncode != 0 and "allocation_input" in build.stderr


def test_a_file_asks_for_the_estimates_only_with_an_allocation(tmp_path):
    from quadrl.policy.actor import Actor

    actor = Actor(input_width(3, True), 4, (32, 32))
    base = {"controller": "adaptive", "hidden": [32, 32], "history": 3, "allocation_input": True}
    with pytest.raises(ValueError, match="allocation_input = true but no motor_allocation"):
        save_policy(tmp_path / "a.safetensors", actor, base)
    with pytest.raises(ValueError, match="allocation_input = 'yes'; it is true or absent"):
        save_policy(tmp_path / "b.safetensors", Actor(input_width(3), 4, (32, 32)), {**base, "allocation_input": "yes"})
    save_policy(tmp_path / "c.safetensors", actor, {**base, "motor_allocation": {}})
