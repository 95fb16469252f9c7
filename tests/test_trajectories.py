"""One trajectory file format for `quadrl evaluate --trajectories` and `quadrl reproduce`."""

import csv

import numpy as np
import pytest

from quadrl import controllers
from quadrl.cli import main
from quadrl.eval.protocol import EvaluationConfig, evaluate
from quadrl.eval.trajectories import ACTION_KEY, TRAJECTORY_KEYS, read_trajectories, write_trajectories


def test_the_cli_writes_the_format_the_report_reads(tmp_path):
    out = tmp_path / "run"
    assert main(["evaluate", "--controller", "hover", "--task", "waypoint", "--successes", "3", "--max-tests", "3",
                 "--trajectories", "--quiet", "--out", str(out)]) == 0
    flights = read_trajectories(out / "trajectories.npz")
    with open(out / "tests.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [t["test"] for t in flights] == [int(r["test"]) for r in rows]
    assert [t["success"] for t in flights] == [r["success"] == "True" for r in rows]
    for t in flights:
        assert t["dt"] == 0.025 and all(t[k].ndim == 2 and t[k].shape[1] == 3 for k in TRAJECTORY_KEYS)
        # the hover controller's commands: every motor at 5323 RPM, action 0, one row per step flown
        assert t[ACTION_KEY].shape == (len(t["position"]) - 1, 4) and np.all(t[ACTION_KEY] == 0.0)


def test_write_then_read_gives_the_recorded_flights(tmp_path):
    result = evaluate(controllers.load("pose-pid"), EvaluationConfig(task="waypoint", successes=2, max_tests=2,
                                                                     record_trajectories=True), progress=False)
    back = read_trajectories(write_trajectories(tmp_path / "t.npz", result.trajectories))
    assert len(back) == len(result.trajectories)
    for a, b in zip(result.trajectories, back):
        assert (a["test"], a["success"], a["dt"]) == (b["test"], b["success"], b["dt"])
        for key in (*TRAJECTORY_KEYS, ACTION_KEY):
            np.testing.assert_array_equal(b[key], np.asarray(a[key]).astype(np.float32).astype(np.float64))


def test_the_actions_are_the_controllers_commands_and_old_files_read_without_them(tmp_path):
    """The recorded actions are what the controller returned, step by step and vehicle by vehicle
    (a controller that keeps its own log gives the same rows); a file of before the actions were
    recorded reads without them."""
    controller = controllers.load("fully-learned")
    returned = []
    act = controller.act
    controller.act = lambda obs, targets: returned.append(act(obs, targets).copy()) or returned[-1]
    config = EvaluationConfig(task="payload", successes=2, max_tests=2, seed=3, record_trajectories=True)
    result = evaluate(controller, config, progress=False)
    log = np.stack(returned)  # (steps, 2 vehicles, 4)
    for i, flight in enumerate(result.trajectories):
        commands = flight[ACTION_KEY]
        assert commands.shape == (len(flight["position"]) - 1, 4) and np.all(np.abs(commands) <= 1.0)
        np.testing.assert_array_equal(commands, log[: len(commands), i].astype(np.float32))
        assert np.ptp(commands, axis=0).min() > 0.05  # a feedback controller's commands vary
    path = write_trajectories(tmp_path / "t.npz", result.trajectories)
    with np.load(path) as data:
        old = {k: data[k] for k in data.files if not k.startswith(f"{ACTION_KEY}_")}
    np.savez(tmp_path / "old.npz", **old)
    back = read_trajectories(tmp_path / "old.npz")
    assert len(back) == 2 and all(ACTION_KEY not in t for t in back)


def test_the_course_legs_script_splits_each_flight_at_its_targets(tmp_path, benchmark_script):
    """``benchmarks/course_legs.py`` on a real course file: its split of each successful flight
    gives the legs ``quadrl evaluate`` recorded in ``tests.csv``, which add up to the completion."""
    out = tmp_path / "course"
    assert main(["evaluate", "--controller", "fully-learned", "--task", "payload", "--successes", "3", "--max-tests", "6",
                     "--trajectories", "--out", str(out), "--quiet"]) == 0
    legs = benchmark_script("course_legs")
    with open(out / "tests.csv", newline="") as f:
        recorded = {int(r["test"]): r for r in csv.DictReader(f) if r["success"] == "True"}
    flights = [f for f in read_trajectories(out / "trajectories.npz") if f["success"]]
    assert len(flights) == len(recorded) >= 3
    for flight in flights:
        split, row = legs.flight_legs(flight), recorded[int(flight["test"])]
        assert [leg["leg"] for leg in split] == ["to_pickup", "to_drop", "to_return"]
        for leg in split:
            assert leg["reached_s"] == pytest.approx(float(row[f"{leg['leg']}_s"]), abs=1e-9)
        assert sum(leg["reached_s"] for leg in split) == pytest.approx(float(row["completion_time"]), abs=1e-9)
        assert all(leg["within_s"] <= leg["reached_s"] + flight["dt"] for leg in split)
        assert split[1]["start_m"] > 1.5 and split[2]["start_m"] > 1.5  # P to D and back: 1.98 m apart
        for leg in split:  # the time spent turning near and level is part of the leg, after the angles first hold
            assert 0.0 <= leg["waiting_on_rates_s"] <= leg["reached_s"] - leg["level_s"] + 1e-9
    rows = legs.summary(str(out / "trajectories.npz"))
    assert [sum(r["last_condition"].values()) for r in rows] == [len(flights)] * 3


def test_the_approach_speed_script_reads_what_the_waypoint_flights_did(tmp_path, benchmark_script):
    """``benchmarks/approach_speed.py`` on a real waypoint file: each flight's start distance is
    the one ``tests.csv`` has, the time to within 0.15 m is a step at which the flight is within it
    and none before is, and the peak speed is at least the mean speed of the way there."""
    out = tmp_path / "waypoint"
    assert main(["evaluate", "--controller", "fully-learned", "--task", "waypoint", "--successes", "4", "--max-tests", "4",
                 "--trajectories", "--out", str(out), "--quiet"]) == 0
    speed = benchmark_script("approach_speed")
    flights = read_trajectories(out / "trajectories.npz")
    assert len(flights) == 4
    for flight in flights:
        r, distance = speed.approach(flight), np.linalg.norm(flight["error"], axis=1)
        assert r["start_m"] == pytest.approx(distance[0]) and r["start_m"] <= 1.0 + 1e-6  # the task's 1 m ball
        step = int(round(r["within_s"] / flight["dt"]))
        assert distance[step] <= 0.15 and (distance[:step] > 0.15).all()
        if step:
            assert r["peak_speed_m_s"] >= (r["start_m"] - 0.15) / r["within_s"] - 1e-9
        assert 0.0 < r["peak_tilt_rad"] < 1.0
    summary = speed.summary(str(out / "trajectories.npz"))
    assert summary["flights"] == summary["arrived"] == 4
