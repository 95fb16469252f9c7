"""The motor allocation (quadrl.policy.allocation): its estimate finds a weak motor from the
commands a torque-balancing loop gives, leaves healthy motors' commands bit for bit, and a policy
file asks for it with one field, a bad value of which is one line; the controller's window keeps
the network's own commands, ``allocation=False`` flies without it, and the exports carry it."""

from __future__ import annotations

import numpy as np
import pytest

from quadrl import controllers
from quadrl.controllers.base import Targets
from quadrl.policy.allocation import ALLOCATION_FLOOR, AllocationSettings, MotorAllocation


def _balancing_loop(efficiency: np.ndarray, steps: int, dt: float = 0.025, settings=AllocationSettings()):
    """Commands of a loop that holds every torque at zero: each motor asked, of its re-scaled
    command, for the thrust that makes the four produced thrusts equal (its efficiency times its
    command squared the same for all four). Returns the allocation after ``steps`` steps."""
    n = len(efficiency)
    allocation = MotorAllocation(n, dt, settings)
    action, still = np.zeros((n, 4)), np.zeros((n, 12))
    for _ in range(steps):
        sent = allocation.allocate(action, still).astype(np.float64)
        produced = efficiency * (1.0 + sent) ** 2
        # the loop raises what it asks of a motor that gives less than the mean, as an attitude loop does
        action = np.clip((1.0 + action) * np.sqrt(produced.mean(axis=1, keepdims=True) / produced) - 1.0, -1.0, 1.0)
        action = 0.5 * action + 0.5 * np.clip(action - action.mean(axis=1, keepdims=True), -1.0, 1.0)  # the collective stays at hover
    return allocation, action


def test_the_estimate_finds_a_weak_motor_and_evens_the_commands():
    efficiency = np.array([[1.0, 1.0, 1.0, 1.0], [0.5, 1.0, 1.0, 1.0], [1.0, 1.0, 0.3, 1.0], [1.0, 0.25, 1.0, 1.0]])
    allocation, action = _balancing_loop(efficiency, steps=40 * 60)  # a minute at 40 Hz, K = 0.25 1/s
    np.testing.assert_allclose(allocation.efficiency, efficiency, rtol=0.05)
    assert np.ptp(action, axis=1).max() < 0.05  # the loop asks all four for the same again
    # a motor weaker than the floor is estimated at the floor, no lower
    floored, _ = _balancing_loop(np.array([[0.1, 1.0, 1.0, 1.0]]), steps=40 * 60)
    assert floored.efficiency[0, 0] == pytest.approx(ALLOCATION_FLOOR) and np.all(floored.efficiency[0, 1:] == 1.0)


def test_healthy_even_commands_pass_unchanged_and_reset_forgets():
    allocation = MotorAllocation(3, 0.01, AllocationSettings())
    still = np.zeros((3, 12))
    action = np.array([[0.1, 0.1, 0.1, 0.1], [-0.3, -0.3, -0.3, -0.3], [1.0, 1.0, 1.0, 1.0]], np.float32)
    for _ in range(100):
        out = allocation.allocate(action, still)
    np.testing.assert_array_equal(out, action)
    assert np.all(allocation.estimate == 1.0)
    for _ in range(100):
        allocation.allocate(np.array([[0.5, 0.0, 0.0, 0.0]] * 3), still)
    assert np.all(allocation.efficiency[:, 0] < 1.0) and np.all(allocation.efficiency[:, 1:] == 1.0)
    allocation.reset([1])
    assert allocation.efficiency[0, 0] < 1.0 and np.all(allocation.efficiency[1] == 1.0)
    assert np.all(allocation.mean_command[1] == 1.0) and not np.all(allocation.mean_command[0] == 1.0)


def test_the_estimate_rests_while_the_vehicle_turns_faster_than_the_gate():
    """At steps where the body rates exceed G the estimate holds, whatever the commands; the
    average of the commands goes on."""
    settings = AllocationSettings()
    allocation = MotorAllocation(2, 0.025, settings)
    obs = np.zeros((2, 12))
    obs[0, 9:12] = (0.0, 0.0, 0.99 * settings.rate_gate)  # within the gate
    obs[1, 9:12] = (0.8 * settings.rate_gate, 0.8 * settings.rate_gate, 0.0)  # |(p, q, r)| = 1.13 G: turning
    for _ in range(200):
        allocation.allocate(np.array([[0.5, 0.0, 0.0, 0.0]] * 2), obs)
    assert allocation.efficiency[0, 0] < 0.9 and np.all(allocation.efficiency[1] == 1.0)
    np.testing.assert_allclose(allocation.mean_command[1], [2.25, 1.0, 1.0, 1.0], rtol=1e-6)


def test_settings_are_validated_in_one_line_each():
    assert AllocationSettings.from_metadata({}) is None
    assert AllocationSettings.from_metadata({"motor_allocation": {"gain_per_s": 1.0}}) == AllocationSettings(gain_per_s=1.0)
    for bad, says in (({"gain_per_s": 0.0}, "motor_allocation.gain_per_s = 0.0 must be a number in (0, 10]"),
                      ({"gain_per_s": 11}, "motor_allocation.gain_per_s = 11 must be a number in (0, 10]"),
                      ({"floor": 1.0}, "motor_allocation.floor = 1.0 must be a number in (0, 1)"),
                      ({"floor": "low"}, "motor_allocation.floor = 'low' must be a number in (0, 1)"),
                      ({"average_s": 0}, "motor_allocation.average_s = 0 must be a number in (0, 10]"),
                      ({"rate_gate": float("nan")}, "motor_allocation.rate_gate = nan must be a number in (0, 100]"),
                      ({"gain": 1.0}, "unknown field(s) ['gain']"), ([0.25], "must be an object")):
        with pytest.raises(ValueError) as err:
            AllocationSettings.from_metadata({"motor_allocation": bad}, where="policy file P")
        assert says in str(err.value) and str(err.value).startswith("policy file P: ") and "\n" not in str(err.value)
    with pytest.raises(ValueError, match="control period dt = 0"):
        MotorAllocation(1, 0, AllocationSettings())


def test_a_policy_file_asks_for_it_and_the_controller_flies_it(tmp_path):
    from quadrl.controllers.learned import shipped_policy_path
    from quadrl.deploy import export
    from quadrl.deploy.onnx_export import onnx_metadata
    from quadrl.pipeline.ship import save_with
    from quadrl.policy.file import save_policy

    path = tmp_path / "allocated.safetensors"
    save_with(shipped_policy_path("adaptive"), "adaptive", {"motor_allocation": {"gain_per_s": 0.5, "floor": 0.3}}, path)
    flown = controllers.load("adaptive", policy=path)
    plain = controllers.load("adaptive", policy=path, allocation=False)
    assert flown.allocation_settings == AllocationSettings(gain_per_s=0.5, floor=0.3) and plain.allocation_settings is None
    # the shipped file flies round 21's rule: the module's T, G and F, with K 0.5, the band and the yaw pattern out
    assert controllers.load("adaptive").allocation_settings == AllocationSettings(gain_per_s=0.5, band=0.05, yaw_free=True)
    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 0.1, (2, 12))
    targets = Targets(np.zeros((2, 3)), np.zeros(2), np.ones(2, bool))
    for c in (flown, plain):
        c.reset(2, 0.025)
    for _ in range(20):
        sent, raw = flown.act(obs, targets), plain.act(obs, targets)
    # the same network and window: the window holds the network's commands, not the re-scaled ones
    np.testing.assert_array_equal(flown.inputs.rows(obs), plain.inputs.rows(obs))
    # what was sent is the network's command re-scaled by the estimate after this step's update
    e = flown.allocation.estimate
    np.testing.assert_allclose(sent, np.clip((1.0 + raw) / np.sqrt(e) - 1.0, -1.0, 1.0), rtol=1e-6, atol=1e-6)
    assert not np.array_equal(sent, raw) and np.all(e <= 1.0) and np.all(e.max(axis=1) == 1.0)
    # a bad field is one line naming the file, and the file is never written
    actor, meta = flown.actor, {k: v for k, v in flown.metadata.items() if k not in ("format", "version", "obs_dim", "act_dim")}
    bad = tmp_path / "bad.safetensors"
    with pytest.raises(ValueError, match=r"motor_allocation.floor = 2.0 must be a number in \(0, 1\)"):
        save_policy(bad, actor, {**meta, "motor_allocation": {"floor": 2.0}})
    assert not bad.exists()
    # the exports carry it (tests/test_export_allocation.py)
    assert "quadrl.motor_allocation" in onnx_metadata(export("adaptive", "onnx", tmp_path / "out.onnx", policy=path)[0])


def test_the_oracle_benchmark_flies_the_truth_and_the_file(benchmark_script):
    """``benchmarks/weak_motor_oracle.py``: with one motor at 0.4 the shipped adaptive network's
    commands re-scaled by the true efficiencies, and the shipped file with its motor allocation,
    fly more of the feasible tests than the network's commands as they are, and the three modes fly
    the same feasible tests."""
    fly = benchmark_script("weak_motor_oracle").success_over_feasible
    network = fly("adaptive", None, 0.4, 0, 24, "network")
    oracle = fly("adaptive", None, 0.4, 0, 24, "oracle")
    as_shipped = fly("adaptive", None, 0.4, 0, 24, "file")
    assert network[1] == oracle[1] == as_shipped[1] > 6
    assert oracle[0] >= network[0] + 3 and as_shipped[0] >= network[0] + 3  # the shipped file flies the allocation


def test_no_allocation_is_for_the_learned_controllers_only(tmp_path):
    from quadrl.controllers.learned import shipped_policy_path
    from quadrl.eval.stress import load_controller
    from quadrl.pipeline.ship import save_with

    with pytest.raises(ValueError, match="--no-allocation is for the learned controllers .* not 'pose-pid'"):
        load_controller("pose-pid", allocation=False)
    path = tmp_path / "allocated.safetensors"
    save_with(shipped_policy_path("adaptive"), "adaptive", {"motor_allocation": {}}, path)
    assert load_controller("adaptive", str(path)).allocation_settings == AllocationSettings()  # an empty object: the module's
    assert load_controller("adaptive", str(path), allocation=False).allocation_settings is None


def test_a_coarse_step_and_a_fast_gain_keep_the_estimates_defined():
    """At 1 Hz with K = 10 1/s a step could push an estimate below zero; the factor is held at
    zero or more, so the estimates stay in [F, 1] and the commands finite."""
    allocation = MotorAllocation(1, 1.0, AllocationSettings(gain_per_s=10.0, average_s=0.5))
    still = np.zeros((1, 12))
    for _ in range(20):
        out = allocation.allocate(np.array([[1.0, -1.0, -1.0, -1.0]]), still)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1.0)
    assert allocation.efficiency.min() == pytest.approx(ALLOCATION_FLOOR) and allocation.efficiency.max() == 1.0


def test_the_costs_benchmark_flies_its_variants(benchmark_script):
    """``benchmarks/allocation_costs.py``: without the allocation no estimate moves; with one motor
    at 0.3 every variant's estimates fall and it flies more tests than the commands as they are;
    the yaw pattern taken out of the excess leaves a pure yaw pattern without effect."""
    costs = benchmark_script("allocation_costs")
    off = costs.fly("off", "motor_fault", 0.3, 16, 0)
    assert off[1] == 1.0
    for variant in ("shipped", "round-20", "no-yaw", "no-yaw-leak", "no-yaw-band"):
        successes, lowest = costs.fly(variant, "motor_fault", 0.3, 16, 0)
        assert lowest < 0.8 and successes > off[0], (variant, successes, lowest, off)
    yaw_only = np.array([[0.2, -0.2, 0.2, -0.2]])
    # every variant starts from round 20's rule, whatever the file asks
    round_20, no_yaw = (cls(1, 0.025, AllocationSettings(band=0.1)) for cls in (costs.Round20Allocation, costs.NoYawAllocation))
    assert round_20.settings == AllocationSettings() and no_yaw.settings == AllocationSettings(yaw_free=True)
    for _ in range(200):
        for allocation in (round_20, no_yaw):
            allocation.allocate(yaw_only, np.zeros((1, 12)))
    assert np.all(no_yaw.efficiency == 1.0)
    assert np.all(round_20.efficiency[0, [1, 3]] == 1.0) and np.all(round_20.efficiency[0, [0, 2]] < 0.9)


def test_the_options_are_checked_and_off_by_default():
    assert AllocationSettings().band == 0.0 and AllocationSettings().yaw_free is False
    for bad, message in (({"band": 0.5}, r"motor_allocation.band = 0.5 must be a number in \[0, 0.5\)"),
                         ({"band": -0.1}, r"motor_allocation.band = -0.1 must be a number in \[0, 0.5\)"),
                         ({"yaw_free": 1}, "motor_allocation.yaw_free = 1 must be true or false")):
        with pytest.raises(ValueError, match=message):
            AllocationSettings(**bad)
    with pytest.raises(ValueError, match="unknown field"):
        AllocationSettings.from_metadata({"motor_allocation": {"bandwidth": 0.1}})
    # a band leaves a deficit within it unapplied and stretches the rest back to full at zero
    banded = MotorAllocation(1, 0.025, AllocationSettings(band=0.1))
    e = np.array([[1.0, 0.95, 0.9, 0.0]])
    np.testing.assert_allclose(banded._applied(e), [[1.0, 1.0, 1.0, 0.0]], atol=1e-15)


def test_the_oracle_benchmark_lists_the_tests_the_estimate_loses(benchmark_script):
    """``weak_motor_oracle.py --losses``: every test it lists is feasible, flown by the oracle and
    lost by the file, with the estimate read where the flight still ran; a file without an
    allocation is refused."""
    oracle = benchmark_script("weak_motor_oracle")
    lost = oracle.losses("adaptive", None, 0.3, 0, 24)
    assert lost, "with one motor at 0.3 the oracle flies tests the estimate loses"
    for row in lost:
        assert row["failure"] and 0 < row["duration_s"] < 40
        assert all(0.2 <= e <= 1.0 for e in row["estimate"].values())
        assert row["estimate"][4.0] <= row["estimate"][0.5] or row["duration_s"] < 4.0
    with pytest.raises(ValueError, match="flies no motor allocation"):
        oracle.losses("fully-learned", None, 0.3, 0, 4)


def test_the_oracle_benchmark_traces_one_test_in_both_flights(benchmark_script):
    """``weak_motor_oracle.py --trace TEST``: both flights' first seconds, the commands sent in
    [-1, 1], the oracle's estimate untouched (it reads the truth) and the file's falling."""
    rows = benchmark_script("weak_motor_oracle").trace("adaptive", None, 0.3, 0, 24, seconds=1.0)
    by_mode = {m: [r for r in rows if r["mode"] == m] for m in ("file", "oracle")}
    for mode, flight in by_mode.items():
        times = [r["t"] for r in flight]
        assert len(flight) >= 5 and times == sorted(times) and times[-1] <= 1.0 + 1e-9, mode
        assert all(len(r["sent"]) == 4 and all(-1.0 <= v <= 1.0 for v in r["sent"]) for r in flight)
        assert len({r["weak"] for r in flight}) == 1
    assert all(r["estimate"] == 1.0 for r in by_mode["oracle"])
    assert by_mode["file"][-1]["estimate"] < 0.7 < by_mode["file"][0]["estimate"]
