"""quadrl stress (SPEC 10): the files it writes, paired and deterministic counts, resume,
Wilson intervals, infeasible tests and one-line errors."""

from __future__ import annotations

import csv
import json
import re

import pytest

from quadrl.cli import main
from quadrl.eval.stress import AXES, Job, StressConfig, job_path, job_problem, load_job, parse_levels, rows_from, run_job, thresholds, wilson

COLUMNS = ["controller", "axis", "level", "tests", "successes", "infeasible", "success_rate", "ci_low", "ci_high"]


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stress")
    code = main(["stress", "--controllers", "pose-pid", "hover", "--axes", "latency", "rpm_max", "--levels", "latency=0,3",
                 "--levels", "rpm_max=10646,4000", "--tests", "6", "--out", str(out), "--quiet", "--workers", "2"])
    assert code == 0
    return out


def test_writes_csv_json_and_png(small_run):
    rows = _read(small_run / "stress.csv")
    assert list(rows[0]) == COLUMNS
    assert len(rows) == 2 * 2 * 2
    meta = json.loads((small_run / "stress.json").read_text())
    assert meta["ladders"] == {"latency": [0, 3], "rpm_max": [10646.0, 4000.0]}
    assert meta["command"].startswith("quadrl stress") and meta["wall_time_s"] > 0 and meta["commit"]
    assert set(meta["thresholds"]) == {"pose-pid", "hover"}
    assert set(meta["ladder_ends"]) == {"latency", "rpm_max"}
    assert meta["ladder_notes"] == []  # two named controllers on given ladders: not the run that sets the built-in ones
    assert (small_run / "stress.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_cap_no_vehicle_can_hover_at_is_all_infeasible(small_run):
    rows = {(r["controller"], r["axis"], float(r["level"])): r for r in _read(small_run / "stress.csv")}
    low = rows[("pose-pid", "rpm_max", 4000.0)]
    assert int(low["infeasible"]) == 6 and low["success_rate"] == "nan"  # out of the rate, not a 0%
    assert int(rows[("pose-pid", "rpm_max", 10646.0)]["infeasible"]) == 0
    assert int(rows[("hover", "latency", 0.0)]["successes"]) == 0  # open loop never completes the course


def test_counts_are_deterministic_paired_and_batch_independent():
    job = Job("pose-pid", "latency", (0, 2), 5, "payload-experiment", None, 0)
    first, again = run_job(job), run_job(job)
    assert first["counts"] == again["counts"]
    # Level 0 of the latency axis is the paper's condition: the same tests as plain evaluate.
    from quadrl import controllers
    from quadrl.eval.protocol import EvaluationConfig, fly_batch

    rows, _ = fly_batch(controllers.load("pose-pid"), EvaluationConfig(task="payload"), 0, 5)
    assert first["counts"][0]["successes"] == sum(r["success"] for r in rows)


def test_resume_reuses_whole_jobs_and_reruns_damaged_ones(small_run, tmp_path, capsys):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(small_run, out)
    before = _read(out / "stress.csv")
    victim = out / "jobs" / "pose-pid-latency.json"
    victim.write_text(victim.read_text()[:40])  # cut mid-file
    stamp = (out / "jobs" / "hover-rpm_max.json").stat().st_mtime_ns
    assert main(["stress", "--controllers", "pose-pid", "hover", "--axes", "latency", "rpm_max", "--levels", "latency=0,3",
                 "--levels", "rpm_max=10646,4000", "--tests", "6", "--out", str(out), "--quiet", "--resume"]) == 0
    assert _read(out / "stress.csv") == before
    assert (out / "jobs" / "hover-rpm_max.json").stat().st_mtime_ns == stamp  # reused, not flown again
    assert json.loads(victim.read_text())["counts"]  # flown again, whole
    err = capsys.readouterr().err
    assert "stress --resume: jobs/pose-pid-latency.json: unreadable (JSONDecodeError); flying it again" in err
    assert "hover-rpm_max" not in err


def test_a_job_of_another_protocol_is_not_reused(tmp_path):
    job = Job("hover", "noise", (0.05,), 2, "payload-experiment", None, 0)
    record = run_job(job)
    from quadrl.io import write_json

    write_json(job_path(tmp_path, job), record)
    assert load_job(job_path(tmp_path, job), job) is not None
    other = Job("hover", "noise", (0.05,), 2, "payload-experiment", None, 1)
    assert load_job(job_path(tmp_path, job), other) is None


def test_a_reshipped_policy_is_flown_again(tmp_path, monkeypatch):
    # The key of a shipped controller's job covers the bytes of the files it loads by default, so
    # `--resume` after shipping another policy (or tuning other gains) does not reuse old counts.
    import quadrl.controllers.learned as learned
    from quadrl.io import write_json

    shipped = tmp_path / "adaptive.safetensors"
    shipped.write_bytes(b"round 4")
    monkeypatch.setattr(learned, "shipped_policy_path", lambda name: shipped)
    job = Job("adaptive", "noise", (0.05,), 2, "payload-experiment", None, 0)
    pid = Job("pose-pid", "noise", (0.05,), 2, "payload-experiment", None, 0)
    record = {"job": job.identity(), "key": job.key, "wall_time_s": 0.0, "counts": [{"tests": 2, "successes": 2}]}
    write_json(job_path(tmp_path, job), record)
    assert load_job(job_path(tmp_path, job), job) is not None
    pid_key = pid.key
    shipped.write_bytes(b"round 5")
    assert load_job(job_path(tmp_path, job), job) is None
    assert "the shipped ones, have changed since" in job_problem(job_path(tmp_path, job), job)[1]
    assert pid.key == pid_key  # the PID's own shipped gains did not change


def test_a_job_counted_by_an_older_rule_is_flown_again(tmp_path, monkeypatch):
    # The motor fault's tests are counted by the hover rule since round 19 (AXES' ``counting``): a
    # job file written under one counting version fails the key under another, and one of an axis
    # whose counting never changed keeps its key.
    import dataclasses

    import quadrl.eval.stress as stress
    from quadrl.io import write_json

    fault = Job("hover", "motor_fault", (0.5,), 2, "payload-experiment", None, 0)
    noise = Job("hover", "noise", (0.05,), 2, "payload-experiment", None, 0)
    for job in (fault, noise):
        write_json(job_path(tmp_path, job), {"job": job.identity(), "key": job.key, "wall_time_s": 0.0,
                                             "counts": [{"tests": 2, "successes": 2}]})
    assert stress.AXES["motor_fault"].counting == 2 and stress.AXES["noise"].counting == 1
    noise_key = noise.key
    older = {**stress.AXES, "motor_fault": dataclasses.replace(stress.AXES["motor_fault"], counting=1)}
    monkeypatch.setattr(stress, "AXES", older)
    assert load_job(job_path(tmp_path, fault), fault) is None
    assert "counted by an older rule" in job_problem(job_path(tmp_path, fault), fault)[1]
    assert noise.key == noise_key and load_job(job_path(tmp_path, noise), noise) is not None


def test_wilson_interval():
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    lo, hi = wilson(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-4)
    assert wilson(0, 0) != wilson(0, 0)  # nan


def test_thresholds_find_the_first_levels_below_90_and_50():
    rec = {"job": {"controller": "c", "axis": "noise", "levels": [0.05, 0.1, 0.2]},
           "counts": [{"tests": 10, "successes": 10, "infeasible": 0}, {"tests": 10, "successes": 7, "infeasible": 0},
                      {"tests": 10, "successes": 2, "infeasible": 0}]}
    assert thresholds(rows_from([rec])) == {"c": {"noise": {"below_90": 0.1, "below_50": 0.2}}}


def test_every_axis_starts_at_the_papers_condition():
    from quadrl.envs.effects import PAPER_DISTURBANCES, parse_disturbances
    from quadrl.sim.vehicle import MAX_RPM

    neutral = {"payload": 0.3, "noise": PAPER_DISTURBANCES["noise"], "motor_delay": PAPER_DISTURBANCES["motor_delay"],
               "latency": 0, "wind": 0.0, "gust": 0.0, "motor_fault": 1.0, "rpm_max": MAX_RPM, "inertia_scale": 1.0}
    for name, axis in AXES.items():
        assert axis.levels[0] == neutral[name], name
        for level in axis.levels:
            parse_disturbances(axis.effects(level), 1)


@pytest.mark.parametrize("argv, needle", [
    (["--axes", "nosie"], "invalid choice"),
    (["--levels", "nosie=1,2"], "unknown axis 'nosie'"),
    (["--levels", "latency="], "empty ladder"),
    (["--levels", "latency=1.5"], "whole number"),
    (["--levels", "motor_fault=0,0.5"], r"\(0, 1\]"),
    (["--levels", "noise=-1"], "noise"),
    (["--levels", "latency"], "AXIS=v1,v2"),
    (["--tests", "0"], "--tests"),
    (["--vehicles", "agile-x"], "invalid choice"),
    (["--control-hz", "0"], "--control-hz"),
])
def test_bad_input_is_one_line(argv, needle, tmp_path, capsys):
    try:
        code = main(["stress", "--controllers", "hover", "--tests", "1", "--out", str(tmp_path / "o"), "--quiet", *argv])
    except SystemExit as stop:  # argparse's own refusals (choices)
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert re.search(needle, err.strip().splitlines()[-1]), err  # one line says it (argparse prints its usage above)


def test_config_refuses_bad_values_in_python():
    with pytest.raises(ValueError, match="axes is empty"):
        StressConfig(controllers=("hover",), axes=())
    with pytest.raises(ValueError, match="empty ladder"):
        StressConfig(controllers=("hover",), levels={"noise": ()})
    with pytest.raises(ValueError, match="unknown axis"):
        parse_levels(["speed=1"])


@pytest.mark.slow
def test_ray_backend_gives_the_local_result(small_run, tmp_path):
    pytest.importorskip("ray")
    code = main(["stress", "--controllers", "pose-pid", "hover", "--axes", "latency", "rpm_max", "--levels", "latency=0,3",
                 "--levels", "rpm_max=10646,4000", "--tests", "6", "--out", str(tmp_path), "--quiet", "--backend", "ray"])
    assert code == 0
    assert _read(tmp_path / "stress.csv") == _read(small_run / "stress.csv")


def _ladder_rows(best_per_axis: dict) -> list[dict]:
    # Two controllers per level: the best is the larger rate, nan (every test infeasible) left out.
    return [{"controller": c, "axis": axis, "level": level, "success_rate": rate if c == "a" else rate / 2}
            for axis, ladder in best_per_axis.items() for c in ("a", "b") for level, rate in ladder]


def test_ladder_ends_finds_ladders_that_stop_early_or_run_on():
    from quadrl.eval.stress import ladder_ends, ladder_notes

    rows = _ladder_rows({"ends": [(0, 0.9), (1, 0.6), (2, 0.3)], "early": [(0, 0.9), (1, 0.55)],
                         "past": [(0, 0.9), (1, 0.4), (2, 0.0), (3, 0.0)], "infeasible": [(0, 0.9), (1, float("nan")), (2, 0.1)]})
    ends = ladder_ends(rows)
    assert ends["ends"] == {"best": [0.9, 0.6, 0.3], "first_below_50": 2, "levels_past": 0}
    assert ends["early"]["first_below_50"] is None and ends["early"]["levels_past"] == 0
    assert ends["past"]["first_below_50"] == 1 and ends["past"]["levels_past"] == 2
    assert ends["infeasible"]["first_below_50"] == 2 and ends["infeasible"]["best"][1] != ends["infeasible"]["best"][1]
    notes = ladder_notes(ends)
    assert len(notes) == 2
    assert notes[0].startswith("ladder early: the best controller is still at 55% at its last level")
    assert notes[1].startswith("ladder past: the best controller falls below 50% at 1 and the ladder goes 2 level(s) further")


def test_the_built_in_ladders_end_where_spec_10_puts_their_end():
    """SPEC 10: each ladder goes on until the best shipped controller is below 50%. Held against the
    README's run (``quadrl stress``, seed 0, every shipped controller, 200 tests, kept in docs/results):
    a controller shipped or re-shipped that moves an end fails here until the ladder follows."""
    from pathlib import Path

    from quadrl.eval.stress import DEFAULT_TESTS, ladder_ends

    kept = _read(Path(__file__).resolve().parent.parent / "docs" / "results" / "stress" / "stress.csv")
    for row in kept:
        row["level"] = float(row["level"])
    ends = ladder_ends(kept)
    assert {a: [float(v) for v in AXES[a].levels] for a in AXES} == \
           {a: list(dict.fromkeys(r["level"] for r in kept if r["axis"] == a)) for a in AXES}, \
           "docs/results/stress is not a run of the built-in ladders: run `quadrl stress` and `python -m quadrl.report.readme update`"
    assert {r["tests"] for r in kept} == {str(DEFAULT_TESTS)}
    for axis, end in ends.items():
        assert end["first_below_50"] is not None and end["levels_past"] == 0, (axis, end)


def test_only_the_readmes_protocol_sets_the_ladders():
    assert StressConfig().sets_the_ladders()
    for changed in ({"seed": 1}, {"tests": 40}, {"controllers": ("pose-pid",)}, {"vehicles": "agile-payload"},
                    {"control_hz": 50.0}):
        assert not StressConfig(**changed).sets_the_ladders(), changed
