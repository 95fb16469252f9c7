"""The half-turn symmetry (:mod:`quadrl.policy.symmetry`): that it is one of the simulator's (a
flight turned by 180 degrees about the target, motors relabelled, observes as the mirror image,
step after step), that the mirror table is its own inverse for every window, that a policy file
asking for it flies a controller that respects it bit for bit, the exports compute the same
actions, and bad metadata gets one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadrl.controllers.learned import LearnedController, shipped_policy_path
from quadrl.deploy import export
from quadrl.deploy.c_export import CFLAGS, CPolicy, compile_shared
from quadrl.deploy.onnx_export import SYMMETRY_KEY, OnnxController, onnx_metadata
from quadrl.deploy.parity import c_window_step, onnx_window_step, record_flights, shadow_window
from quadrl.envs.observation import Measurement
from quadrl.pipeline.ship import save_with
from quadrl.policy.file import load_policy
from quadrl.policy.history import input_width
from quadrl.policy.symmetry import (ACTION_SOURCE, DIAGONAL_ACTION_SOURCE, DIAGONAL_OBS_SIGN, DIAGONAL_OBS_SOURCE, OBS_SIGN,
                                    mirror_rows, mirror_table, mirror_tables, symmetric_actions, symmetry_from_metadata)
from quadrl.sim.simulator import Simulator
from quadrl.sim.vehicle import Vehicles

DT = 1.0 / 40.0


def _shipped_network_with(symmetry: str, folder):
    path = folder / f"adaptive-{symmetry}.safetensors"
    save_with(shipped_policy_path("adaptive"), "adaptive", {"symmetry": symmetry}, path)
    return path


@pytest.fixture(scope="module")
def symmetric_file(tmp_path_factory):
    """The shipped network averaged over the half turn alone."""
    return _shipped_network_with("half-turn", tmp_path_factory.mktemp("symmetry"))


@pytest.fixture(scope="module")
def group_file(tmp_path_factory):
    """The shipped network averaged over the half turn and the diagonal reflections."""
    return _shipped_network_with("half-turn+diagonals", tmp_path_factory.mktemp("symmetry"))


def test_the_half_turn_is_a_symmetry_of_the_simulator():
    """Vehicle 1 starts as vehicle 0 turned by pi about the vertical through the target (the
    origin, yaw 0) and relabelled (roll and pitch negated, yaw kept; world velocity and body rates
    turned), and flies vehicle 0's motor commands with motors 1 <-> 3, 2 <-> 4: its observation is
    vehicle 0's times OBS_SIGN at every step. A wrong sign or motor in the tables fails here."""
    rng = np.random.default_rng(0)
    vehicles = Vehicles([9.0, 9.0], [0.12, 0.12], [0.25, 0.25], [1.1, 1.1])
    sim = Simulator(vehicles, DT)
    p, euler, v, w = rng.normal(0, 0.5, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3), rng.normal(0, 0.5, 3)
    turn = np.array([-1.0, -1.0, 1.0])
    sim.reset(position=np.stack([p, p * turn]), euler=np.stack([euler, euler * [-1.0, -1.0, 1.0]]),
              velocity=np.stack([v, v * turn]), rates=np.stack([w, w * turn]))
    measurement = Measurement(2)
    target, yaw = np.zeros((2, 3)), np.zeros(2)
    for step in range(40):
        measurement.update(sim.state, target, yaw)
        obs = measurement.obs
        np.testing.assert_allclose(obs[1], obs[0] * OBS_SIGN, atol=1e-9, err_msg=f"step {step}")
        rpm = vehicles.hover_rpm[0] * (1.0 + rng.normal(0, 0.05, 4))
        sim.step(np.stack([rpm, rpm[ACTION_SOURCE]]))


def test_the_diagonal_reflection_is_a_symmetry_of_the_simulator():
    """Vehicle 1 starts as vehicle 0 reflected in the plane x = y (position and world velocity
    with x and y swapped, the quaternion (w, -y, -x, -z), the body rates (-q, -p, -r)) and flies
    vehicle 0's motor commands with motors 1 <-> 4, 2 <-> 3: its state stays vehicle 0's
    reflection (to rounding), and its observation is DIAGONAL_OBS_SIGN * obs[DIAGONAL_OBS_SOURCE]
    to first order in the tilt (the Euler angles' second-order term, measured here)."""
    from quadrl.sim.state import POS, QUAT, RATES, VEL

    rng = np.random.default_rng(5)
    vehicles = Vehicles([9.0, 9.0], [0.12, 0.12], [0.25, 0.25], [1.1, 1.1])
    sim = Simulator(vehicles, DT)
    p, euler, v, w = rng.normal(0, 0.5, 3), rng.normal(0, 0.05, 3), rng.normal(0, 0.5, 3), rng.normal(0, 0.5, 3)
    sim.reset(position=np.stack([p, p]), euler=np.stack([euler, euler]), velocity=np.stack([v, v]), rates=np.stack([w, w]))

    def reflected(s):
        out = s.copy()
        out[POS], out[VEL] = s[POS][[1, 0, 2]], s[VEL][[1, 0, 2]]
        qw, qx, qy, qz = s[QUAT]
        out[QUAT] = [qw, -qy, -qx, -qz]
        out[RATES] = -s[RATES][[1, 0, 2]]
        return out
    sim.state[1] = reflected(sim.state[0])
    measurement = Measurement(2)
    target, yaw = np.zeros((2, 3)), np.zeros(2)
    for step in range(40):
        np.testing.assert_allclose(sim.state[1], reflected(sim.state[0]), atol=1e-9, err_msg=f"step {step}")
        measurement.update(sim.state, target, yaw)
        obs = measurement.obs
        mirrored = obs[0][DIAGONAL_OBS_SOURCE] * DIAGONAL_OBS_SIGN
        tilt = np.abs(obs[0, 4:6]).max()
        np.testing.assert_allclose(obs[1], mirrored, atol=tilt * tilt + 1e-9, err_msg=f"step {step}")
        exact = [0, 1, 2, 6, 7, 8, 9, 10, 11]  # positions, velocities, rates: no angle in them
        np.testing.assert_allclose(obs[1, exact], mirrored[exact], atol=1e-9, err_msg=f"step {step}")
        rpm = vehicles.hover_rpm[0] * (1.0 + rng.normal(0, 0.02, 4))
        sim.step(np.stack([rpm, rpm[DIAGONAL_ACTION_SOURCE]]))


@pytest.mark.parametrize("element", ["half-turn", "diagonal", "anti-diagonal"])
@pytest.mark.parametrize("history", [None, 0, 1, 3, 8])
def test_the_mirror_is_its_own_inverse(history, element):
    width = 12 if history is None else input_width(history)
    table = mirror_table(history, element)
    assert table[0].shape == table[1].shape == (width,)
    rows = np.random.default_rng(1).normal(0, 1, (5, width)).astype(np.float32)
    once = mirror_rows(rows, table)
    assert not np.array_equal(once, rows) and np.array_equal(mirror_rows(once, table), rows)
    if history and element == "half-turn":  # the period and the current yaw error stay; the last action's motors swap
        assert once[0, -1] == rows[0, -1] and once[0, 3] == rows[0, 3]
        first_action = 12 * (history + 1)
        assert np.array_equal(once[:, first_action : first_action + 4], rows[:, first_action + ACTION_SOURCE])


def test_a_symmetric_policy_respects_the_symmetry_bit_for_bit(symmetric_file):
    plain = LearnedController("adaptive", symmetry=False)
    controller = LearnedController("adaptive", symmetric_file)
    assert plain.symmetry is None and controller.symmetry == "half-turn"
    table = mirror_table(controller.history)
    rows = np.random.default_rng(2).normal(0, 0.5, (300, input_width(controller.history))).astype(np.float32)
    actions, mirrored = controller.actions(rows), controller.actions(mirror_rows(rows, table))
    assert np.array_equal(mirrored, actions[:, ACTION_SOURCE])
    assert not np.array_equal(plain.actions(mirror_rows(rows, table)), plain.actions(rows)[:, ACTION_SOURCE])
    # The same bits at any batch size (its two passes are blocked like the network's).
    assert np.array_equal(controller.actions(rows[:1]), actions[:1])


def test_the_four_maps_commute_and_the_averaged_policy_respects_each_bit_for_bit(group_file, symmetric_file):
    """The half turn, the two diagonal reflections: each its own inverse, the half turn after the
    diagonal is the anti-diagonal, and the controller averaged over the four has
    ``pi(M x) = P pi(x)`` exactly for each map, at any batch size."""
    controller = LearnedController("adaptive", group_file)
    assert controller.symmetry == "half-turn+diagonals" and len(controller.mirror) == 3
    half, diagonal, anti = controller.mirror
    rows = np.random.default_rng(6).normal(0, 0.5, (200, input_width(controller.history))).astype(np.float32)
    assert np.array_equal(mirror_rows(mirror_rows(rows, diagonal), half), mirror_rows(rows, anti))
    assert np.array_equal(mirror_rows(mirror_rows(rows, half), diagonal), mirror_rows(rows, anti))
    assert np.array_equal(anti[2], ACTION_SOURCE[DIAGONAL_ACTION_SOURCE])
    actions = controller.actions(rows)
    for table in controller.mirror:
        assert np.array_equal(controller.actions(mirror_rows(rows, table)), actions[:, table[2]])
    assert np.array_equal(controller.actions(rows[:1]), actions[:1])
    half_turn_only = LearnedController("adaptive", symmetric_file)
    assert half_turn_only.symmetry == "half-turn" and not np.allclose(half_turn_only.actions(rows), actions, atol=1e-3)


def test_symmetric_actions_sum_in_the_exports_order():
    rng = np.random.default_rng(7)
    a, b, c, d = (rng.normal(0, 1, (5, 4)).astype(np.float32) for _ in range(4))
    tables = mirror_tables("half-turn+diagonals", None)
    got = symmetric_actions(a, [b, c, d], [t[2] for t in tables])
    want = np.float32(0.25) * ((a + b[:, tables[0][2]]) + (c[:, tables[1][2]] + d[:, tables[2][2]]))
    assert got.dtype == np.float32 and np.array_equal(got, want)
    assert np.array_equal(symmetric_actions(a, [b], [ACTION_SOURCE]), np.float32(0.5) * (a + b[:, ACTION_SOURCE]))
    with pytest.raises(ValueError, match=r"element = 'quarter-turn' must be one of \['half-turn', 'diagonal', 'anti-diagonal'\]"):
        mirror_table(8, "quarter-turn")
    with pytest.raises(ValueError, match="2 mirrored actions for 3 maps"):
        symmetric_actions(a, [b, c], [t[2] for t in tables])
    with pytest.raises(ValueError, match="must be one of"):
        mirror_tables("quarter-turn", None)


@pytest.mark.parametrize("which", ["symmetric_file", "group_file"])
def test_exports_fly_the_symmetric_controller(which, tmp_path, request):
    symmetric_file = request.getfixturevalue(which)
    reference = LearnedController("adaptive", symmetric_file)
    onnx_path = export("adaptive", "onnx", tmp_path / "sym.onnx", policy=symmetric_file)[0]
    source, header = export("adaptive", "c", tmp_path / "sym.c", policy=symmetric_file)
    meta = json.loads(onnx_metadata(onnx_path)[SYMMETRY_KEY])
    assert meta["symmetry"] == reference.symmetry and meta["source"] == mirror_table(reference.history)[0].tolist()
    assert [e["source"] for e in meta["elements"]] == [t[0].tolist() for t in reference.mirror]
    assert "symmetric_network(in, action);" in source.read_text() and "mirror image" in header.read_text()
    assert "symmetric_network" not in export("adaptive", "c", tmp_path / "plain.c", symmetry=False)[0].read_text()
    flights = record_flights(reference, tests=4)
    policy = CPolicy(compile_shared(source, tmp_path / "libsym.so", (*CFLAGS, "-march=native")))
    policy.reset(flights.obs.shape[1])
    c = shadow_window(reference, flights.obs, DT, c_window_step(policy))
    onnx = OnnxController(onnx_path)
    onnx.reset(flights.obs.shape[1], DT)
    o = shadow_window(reference, flights.obs, DT, onnx_window_step(onnx))
    for result in (c, o):
        assert result["same_observations"] and result["action"] <= 1e-5 and result["window_action"] <= 1e-5


def test_no_symmetry_flies_the_network_as_trained(symmetric_file, tmp_path):
    from quadrl.eval.stress import load_controller

    plain = LearnedController("adaptive", symmetry=False)
    off = load_controller("adaptive", str(symmetric_file), symmetry=False)
    assert off.symmetry is None and off.mirror is None
    rows = np.random.default_rng(4).normal(0, 0.5, (7, input_width(off.history))).astype(np.float32)
    assert np.array_equal(off.actions(rows), plain.actions(rows))
    with pytest.raises(ValueError, match="--no-symmetry is for the learned controllers"):
        load_controller("pose-pid", symmetry=False)
    with pytest.raises(ValueError, match="symmetry = 1 must be True or False"):
        LearnedController("adaptive", symmetric_file, symmetry=1)
    source, _ = export("adaptive", "c", tmp_path / "off.c", policy=symmetric_file, symmetry=False)
    assert "symmetric_network" not in source.read_text()
    with pytest.raises(ValueError, match="keeps the symmetry"):
        export("adaptive", "safetensors", tmp_path / "off.safetensors", policy=symmetric_file, symmetry=False)


def test_bad_symmetry_metadata_is_one_line(symmetric_file, tmp_path):
    with pytest.raises(ValueError, match=r"symmetry = 'quarter-turn' must be one of \['half-turn', 'half-turn\+diagonals'\] or null"):
        symmetry_from_metadata({"symmetry": "quarter-turn"}, "adaptive")
    with pytest.raises(ValueError, match="velocity setpoints|command the motors.*not 'cascade'"):
        symmetry_from_metadata({"symmetry": "half-turn"}, "cascade")
    _, meta = load_policy(symmetric_file)
    assert meta["symmetry"] == "half-turn"
    bad = tmp_path / "bad.safetensors"
    with pytest.raises(ValueError, match="must be one of"):
        save_with(shipped_policy_path("adaptive"), "adaptive", {"symmetry": True}, bad)
    assert not bad.exists()


@pytest.mark.parametrize("symmetry", ["half-turn", "half-turn+diagonals"])
@pytest.mark.parametrize("integral", [True, False])
def test_a_symmetric_fully_learned_policy_exports_too(tmp_path, integral, symmetry):
    """The 12-value path (no window): C and ONNX against the Python controller over recorded
    payload flights replayed open loop (the paper's policies read no past actions, so a replay is
    a fair test), with and without the integral."""
    from quadrl.deploy.parity import replay

    path = tmp_path / "fl-sym.safetensors"
    save_with(shipped_policy_path("fully-learned"), "fully-learned", {"symmetry": symmetry}, path)
    reference = LearnedController("fully-learned", path, integral=integral)
    assert reference.symmetry == symmetry
    obs = record_flights(LearnedController("fully-learned"), tests=4).obs[:300]
    expected, _ = replay(reference, obs, DT)
    source, _ = export("fully-learned", "c", tmp_path / "fl.c", policy=path, integral=integral)
    policy = CPolicy(compile_shared(source, tmp_path / "libfl.so"))
    policy.reset(obs.shape[1])
    got = np.stack([policy.act(o) for o in obs])
    assert np.abs(got - expected).max() <= 1e-5
    onnx = OnnxController(export("fully-learned", "onnx", tmp_path / "fl.onnx", policy=path, integral=integral)[0])
    got, _ = replay(onnx, obs, DT)
    assert np.abs(got - expected).max() <= 1e-5
    # The averaged actions are not the network's: the mirror is in the file.
    plain, _ = replay(LearnedController("fully-learned", integral=integral), obs, DT)
    assert np.abs(plain - expected).max() > 1e-3


@pytest.mark.parametrize("symmetry", ["half-turn", "half-turn+diagonals"])
def test_the_learners_averaged_actor_is_the_flown_average(symmetry):
    """:class:`SymmetricActor` (what a run with ``AdaptiveConfig.symmetry`` trains): its
    deterministic action is :func:`averaged_actions` of the network, the controller's, bit for
    bit; it respects every map of the group bit for bit; its sample is the images' samples
    averaged, with the images' mean log-probability, and the gradient reaches the actor."""
    import torch

    from quadrl.policy.actor import Actor, SymmetricActor
    from quadrl.policy.symmetry import averaged_actions

    torch.manual_seed(0)
    history = 3
    tables = mirror_tables(symmetry, history)
    actor = Actor(input_width(history), 4, (32, 32))
    averaged = SymmetricActor(actor, tables)
    rows = np.random.default_rng(1).normal(0, 0.5, (7, input_width(history))).astype(np.float32)
    with torch.no_grad():
        got = averaged.deterministic(torch.from_numpy(rows)).numpy()
        flown = averaged_actions(lambda x: actor.deterministic(torch.from_numpy(x)).numpy(), rows, tables)
        np.testing.assert_array_equal(got, flown)  # the same float32 sums in the same order
        for source, sign, action_source in tables:
            image = averaged.deterministic(torch.from_numpy(mirror_rows(rows, (source, sign)))).numpy()
            np.testing.assert_array_equal(image, got[:, action_source])

    torch.manual_seed(5)
    action, log_prob = averaged.sample(torch.from_numpy(rows))
    torch.manual_seed(5)
    each, each_log_prob = actor.sample(averaged.images(torch.from_numpy(rows)))
    parts = each.chunk(1 + len(tables))
    terms = [parts[0], *(m[:, t[2]] for m, t in zip(parts[1:], tables))]
    np.testing.assert_allclose(action.detach().numpy(), torch.stack(terms).mean(0).detach().numpy(), atol=1e-6)
    np.testing.assert_allclose(log_prob.detach().numpy(), each_log_prob.view(1 + len(tables), -1).mean(0).detach().numpy(), atol=1e-5)
    (action.sum() + log_prob.sum()).backward()
    assert actor.mean.weight.grad is not None and actor.mean.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="2 mirror maps"):
        SymmetricActor(actor, tables[:1] * 2)
