"""The experiment protocol, its metrics and ``quadrl evaluate``."""

import json
import math

import numpy as np
import pytest

from quadrl import controllers
from quadrl.cli import main
from quadrl.eval.metrics import final_errors, mean_ci95, settling_time
from quadrl.eval.protocol import EvaluationConfig, evaluate, summarize

SUMMARY_FIELDS = (
    "controller", "task", "tests", "successes", "success_rate", "settling_time_mean", "settling_time_std",
    "horizontal_error_mean", "vertical_error_mean", "completion_time_mean", "completion_time_ci95",
)


def test_settling_time_rule():
    dt = 0.5
    assert settling_time([0.0, 0.5, 0.3, 0.05, 0.02, 0.0], dt) == pytest.approx(1.5)  # calm from sample 3
    assert settling_time([0.0, 0.5, 0.05, 0.2, 0.02, 0.0], dt) == pytest.approx(2.0)  # a late bump resets it
    assert settling_time([0.0, 0.5, 0.3, 0.2], dt) == pytest.approx(1.5)  # never settles: the duration
    assert settling_time([0.0, 0.05, 0.1], dt) == 0.0  # 0.1 m/s counts as settled


def test_confidence_interval_on_hand_made_series():
    mean, half = mean_ci95([1.0, 2.0, 3.0, 4.0])
    # t(0.975, 3) = 3.182446; s = 1.290994; half = t s / 2.
    assert mean == pytest.approx(2.5)
    assert half == pytest.approx(3.182446 * 1.290994 / 2.0, rel=1e-5)
    assert math.isnan(mean_ci95([5.0])[1])
    assert math.isnan(mean_ci95([])[0])


def test_final_errors_use_the_last_second():
    dt = 0.25
    err = np.zeros((12, 3))
    err[-4:] = [3.0, 4.0, -2.0]  # the last second: 4 samples
    err[:-4] = [100.0, 0.0, 100.0]
    h, v = final_errors(err, dt)
    assert h == pytest.approx(5.0) and v == pytest.approx(2.0)


def test_summarize_hand_made_rows():
    rows = [
        {"success": True, "failure": "", "settling_time": 4.0, "horizontal_error": 0.01, "vertical_error": 0.02, "completion_time": math.nan},
        {"success": False, "failure": "tilt", "settling_time": math.nan, "horizontal_error": math.nan, "vertical_error": math.nan, "completion_time": math.nan},
        {"success": True, "failure": "", "settling_time": 6.0, "horizontal_error": 0.03, "vertical_error": 0.04, "completion_time": math.nan},
    ]
    s = summarize("x", EvaluationConfig(task="waypoint"), rows)
    assert s["tests"] == 3 and s["successes"] == 2 and s["success_rate"] == pytest.approx(2 / 3)
    assert s["settling_time_mean"] == pytest.approx(5.0) and s["settling_time_std"] == pytest.approx(math.sqrt(2.0))
    assert s["horizontal_error_mean"] == pytest.approx(0.02) and s["failures"]["tilt"] == 1


@pytest.mark.parametrize("task", ["waypoint", "payload"])
def test_pose_pid_protocol_reaches_target_successes(task):
    result = evaluate(controllers.load("pose-pid", gains="paper-pose"), EvaluationConfig(task=task, successes=6, max_tests=40, batch_size=4, seed=3), progress=False)
    s = result.summary
    assert s["successes"] == 6 and s["tests"] >= 6
    assert result.rows[-1]["success"], "the run stops at the test that brings the last success"
    if task == "waypoint":
        assert 0.0 < s["settling_time_mean"] <= 12.5 and s["horizontal_error_mean"] < 0.1
    else:
        assert 0.0 < s["completion_time_mean"] < 37.5 and np.isfinite(s["completion_time_ci95"])


def test_protocol_is_deterministic_and_batch_independent():
    config = dict(task="payload", successes=3, max_tests=10, seed=5)
    pid = lambda: controllers.load("pose-pid", gains="paper-pose")  # noqa: E731
    a = evaluate(pid(), EvaluationConfig(batch_size=3, **config), progress=False)
    b = evaluate(pid(), EvaluationConfig(batch_size=7, **config), progress=False)
    c = evaluate(pid(), EvaluationConfig(batch_size=3, **{**config, "seed": 6}), progress=False)
    assert a.rows == b.rows
    assert a.rows != c.rows


def test_a_sweep_in_one_batch_flies_what_batches_of_128_fly():
    # Map sweeps fly in one batch (report.experiments.MAP_BATCH_SIZE); a learned policy with its
    # integral, on the disturbed course, gives the same rows in one batch as in small ones.
    config = dict(task="payload", disturbances=True, successes=24, max_tests=24, seed=1_000_003)
    one = evaluate(controllers.load("fully-learned"), EvaluationConfig(batch_size=24, **config), progress=False)
    small = evaluate(controllers.load("fully-learned"), EvaluationConfig(batch_size=5, **config), progress=False)
    assert one.rows == small.rows and 0 < one.summary["successes"]


def test_progress_moves_within_a_batch_and_never_past_the_tests():
    told = []
    config = EvaluationConfig(task="payload", successes=5, max_tests=30, batch_size=12, seed=2)  # flights end apart
    result = evaluate(controllers.load("pose-pid", gains="paper-pose"), config, progress=False, on_tests=told.append)
    assert len(told) > 1 and all(k > 0 for k in told)  # more than one tick for a single batch of 12
    assert result.summary["tests"] <= sum(told) <= config.max_tests


def test_hover_controller_fails_everything_with_reasons():
    result = evaluate(controllers.load("hover"), EvaluationConfig(task="waypoint", successes=1, max_tests=16, batch_size=16), progress=False)
    assert result.summary["tests"] == 16 and result.summary["successes"] == 0
    assert all(r["failure"] in ("out_of_bounds", "tilt") for r in result.rows)


def test_evaluate_command_writes_csv_and_json(tmp_path, capsys):
    out = tmp_path / "ev"
    rc = main(["evaluate", "--controller", "hover", "--task", "payload", "--successes", "1", "--max-tests", "5", "--seed", "2", "--out", str(out), "--quiet", "--trajectories"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    for field in SUMMARY_FIELDS:
        assert field in summary
    assert summary["tests"] == 5 and summary["task"] == "payload" and summary["disturbances"] is True
    lines = (out / "tests.csv").read_text().splitlines()
    assert len(lines) == 6 and lines[0].startswith("test,seed,d,r,L,m,success,failure")
    assert (out / "trajectories.npz").exists()
    printed = capsys.readouterr().out
    assert "success rate" in printed and "0.0%" in printed
    rc2 = main(["evaluate", "--controller", "hover", "--task", "payload", "--successes", "1", "--max-tests", "5", "--seed", "2", "--out", str(tmp_path / "ev2"), "--quiet"])
    assert rc2 == 0
    assert (tmp_path / "ev2" / "tests.csv").read_text() == (out / "tests.csv").read_text()


def test_evaluate_bad_arguments(capsys):
    assert main(["evaluate", "--controller", "hover", "--task", "payload", "--successes", "0"]) == 2
    assert "successes" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", "--controller", "nope", "--task", "payload"])
    with pytest.raises(ValueError, match="unknown"):
        controllers.load("nope")


def test_course_rows_give_each_legs_time():
    """The payload course's rows split the completion time leg by leg (spawn to P, P to D, D to
    P): a finished course's legs add up to its completion time, a failed one has no time for the
    legs it did not finish; the summary gives each leg's mean over the successes."""
    from quadrl.eval.protocol import COURSE_LEGS

    result = evaluate(controllers.load("fully-learned"), EvaluationConfig(task="payload", successes=12, max_tests=40, seed=4,
                                                                           disturbances={"motor_fault": 0.5}), progress=False)
    assert COURSE_LEGS == ("to_pickup", "to_drop", "to_return")
    legs = np.array([[r[f"{leg}_s"] for leg in COURSE_LEGS] for r in result.rows])
    ok = np.array([r["success"] for r in result.rows])
    reached = np.array([r["waypoints_reached"] for r in result.rows])
    np.testing.assert_allclose(legs[ok].sum(axis=1), [r["completion_time"] for r in result.rows if r["success"]], atol=1e-9)
    assert np.all(legs[ok] > 0.0) and (~ok).any()  # motor_fault 0.5 fails some courses
    for row_legs, n in zip(legs[~ok], reached[~ok]):
        assert np.all(np.isfinite(row_legs[:n])) and np.all(np.isnan(row_legs[n:]))
    assert result.summary["legs_mean_s"] == pytest.approx(dict(zip(COURSE_LEGS, legs[ok].mean(axis=0))))
    assert "legs_mean_s" not in evaluate(controllers.load("fully-learned"), EvaluationConfig(
        task="waypoint", successes=2, max_tests=2), progress=False).summary
