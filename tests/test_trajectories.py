"""One trajectory file format for `quadrl evaluate --trajectories` and `quadrl reproduce`."""

import csv

import numpy as np

from quadrl import controllers
from quadrl.cli import main
from quadrl.eval.protocol import EvaluationConfig, evaluate
from quadrl.eval.trajectories import TRAJECTORY_KEYS, read_trajectories, write_trajectories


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


def test_write_then_read_gives_the_recorded_flights(tmp_path):
    result = evaluate(controllers.load("pose-pid"), EvaluationConfig(task="waypoint", successes=2, max_tests=2,
                                                                     record_trajectories=True), progress=False)
    back = read_trajectories(write_trajectories(tmp_path / "t.npz", result.trajectories))
    assert len(back) == len(result.trajectories)
    for a, b in zip(result.trajectories, back):
        assert (a["test"], a["success"], a["dt"]) == (b["test"], b["success"], b["dt"])
        for key in TRAJECTORY_KEYS:
            np.testing.assert_array_equal(b[key], np.asarray(a[key]).astype(np.float32).astype(np.float64))
