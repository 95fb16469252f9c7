"""``quadrl reproduce`` on a tiny budget: every file it promises, tables beside the paper's, the
same numbers for the same seed, and a report page that a real browser renders."""

import csv
import json
import math
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from quadrl.eval.stress import AXES

from quadrl.cli import main
from quadrl.controllers.learned import shipped_policy_path
from quadrl.eval.protocol import EvaluationConfig, EvaluationResult
from quadrl.report import tables
from quadrl.report.experiments import (
    CONTROLLERS,
    EXPERIMENTS,
    MAP_EXPERIMENTS,
    ReproduceConfig,
    Results,
    run_experiments,
)
from quadrl.report.figures import wilson_interval

FIGURES = (
    "success-maps-waypoint.png", "success-maps-payload.png", "waypoint-position.png", "waypoint-attitude.png",
    "training-curves.png", "payload-heatmap-xy.png", "payload-heatmap-xz.png", "fixed-vs-randomized.png", "stress.png",
    "tuning-curves.png", "training-curves-adaptive.png",
)


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    code = main(["reproduce", "--successes", "2", "--max-tests", "3", "--map-tests", "4", "--stress-tests", "2",
                 "--out", str(out), "--quiet"])
    assert code == 0
    return out


def test_reproduce_has_the_robustness_section(tiny_report):
    out = tiny_report
    assert not (out / "stress").exists()  # quadrl stress's own default folder stays untouched
    with open(out / "stress-suite" / "stress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["axis"] for r in rows} == set(AXES)
    assert all(int(r["tests"]) == 2 for r in rows)
    for name in ("agile", "stress", "randomization", "separation"):
        assert (out / "tables" / f"{name}.csv").stat().st_size > 0
    with open(out / "tables" / "separation.csv", newline="") as f:
        compared = [r["controller"] for r in csv.DictReader(f)]
    assert "adaptive" in compared  # the controllers flown beside the paper's three (stress_figure.LABELS)
    for controller in CONTROLLERS:
        for experiment in ("agile-waypoint", "agile-payload"):
            summary = json.loads((out / "experiments" / controller / experiment / "summary.json").read_text())
            assert summary["control_hz"] == 100.0 and summary["vehicles"].startswith("agile-")
    report = (out / "report.md").read_text()
    assert "## Beyond the paper: robustness" in report and "## Beyond the paper: agile vehicles" in report
    assert "## Beyond the paper: where the other controllers part from the paper's" in report


def test_reproduce_writes_every_file(tiny_report):
    out = tiny_report
    for controller in CONTROLLERS:
        for experiment in [e.name for e in EXPERIMENTS] + [f"map-{e}" for e in MAP_EXPERIMENTS]:
            folder = out / "experiments" / controller / experiment
            with open(folder / "tests.csv", newline="") as f:
                rows = list(csv.DictReader(f))
            summary = json.loads((folder / "summary.json").read_text())
            assert len(rows) == summary["tests"] >= 1
            if experiment.startswith("map-"):
                assert summary["tests"] == 4  # a sweep flies exactly --map-tests vehicles
            else:
                assert summary["successes"] <= 2 and summary["tests"] <= 3
    for name in ("waypoint", "payload", "waypoint-disturbed", "payload-undisturbed", "failures"):
        assert (out / "tables" / f"{name}.csv").stat().st_size > 0
    for name in FIGURES:
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta = json.loads((out / "reproduce.json").read_text())
    assert sorted(meta["figures"]) == sorted(FIGURES)
    assert meta["config"]["successes"] == 2 and meta["wall_time_s"] > 0
    markdown = (out / "report.md").read_text()
    for name in FIGURES:
        assert f"figures/{name}" in markdown


def test_tables_stand_beside_the_papers(tiny_report):
    with open(tiny_report / "tables" / "payload.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by_key = {(r["controller"], r["metric"]): r for r in rows}
    row = by_key[("fully learned", "success rate")]
    assert row["paper"] == "65.8%"
    ours = float(row["ours_value"])
    assert float(row["difference_value"]) == pytest.approx((ours - 0.658) * 100)
    assert by_key[("pose PID", "completion time (s)")]["paper"] == "25.319 ± 1.250"
    assert by_key[("fixed-vehicle SAC", "success rate")]["paper"] == "-"  # the paper has no such figure
    with open(tiny_report / "tables" / "waypoint.csv", newline="") as f:
        metrics = {(r["controller"], r["metric"]) for r in csv.DictReader(f)}
    assert ("cascade", "settling time (s)") in metrics and ("pose PID", "vertical error (m)") in metrics


def _fake_result(controller: str, task: str, successes: int, tests: int, completion: float = math.nan) -> EvaluationResult:
    summary = {
        "success_rate": successes / tests, "successes": successes, "tests": tests,
        "settling_time_mean": 6.0, "settling_time_std": 1.0, "horizontal_error_mean": 0.03, "horizontal_error_std": 0.01,
        "vertical_error_mean": 0.01, "vertical_error_std": 0.005,
        "completion_time_mean": completion, "completion_time_ci95": 0.5,
    }
    return EvaluationResult(controller, EvaluationConfig(task=task), [], summary)


def test_table_differences_on_hand_made_summaries():
    results = Results(experiments={
        ("fully-learned", "waypoint"): _fake_result("fully-learned", "waypoint", 95, 100),
        ("cascade", "payload"): _fake_result("cascade", "payload", 50, 100, completion=12.0),
    })
    waypoint = {r["metric"]: r for r in tables.waypoint_rows(results)}
    assert waypoint["success rate"]["ours"] == "95.0% (95 of 100)"
    assert waypoint["success rate"]["difference"] == "-5.0 pp"  # against the paper's 100%
    assert waypoint["settling time (s)"]["difference"] == "-0.21"  # 6.00 - 6.21
    assert waypoint["horizontal error (m)"]["ours"] == "0.030 (0.010)"
    payload = {r["metric"]: r for r in tables.payload_rows(results)}
    assert payload["success rate"]["difference"] == "+8.7 pp"  # 50% - 41.3%
    assert payload["completion time (s)"]["ours"] == "12.000 ± 0.500"
    assert payload["completion time (s)"]["difference"] == "-1.364"
    markdown = tables.markdown(tables.payload_rows(results)).splitlines()
    assert markdown[0] == "| controller | metric | ours | paper | difference |"
    assert markdown[3].startswith("|  | precise success rate")  # the controller is named once per group
    assert markdown[4].startswith("|  | completion time")


def test_wilson_interval_on_hand_made_counts():
    lo, hi = wilson_interval(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)


def _nan_equal(rows: list[dict]) -> list[dict]:
    """Rows with every NaN as one marker: rows that came back from worker processes hold NaNs
    that are equal in value but not the same object, and NaN != NaN."""
    return [{k: ("NaN" if isinstance(v, float) and v != v else v) for k, v in row.items()} for row in rows]


def test_same_seed_same_numbers(tmp_path):
    config = ReproduceConfig(controllers=("pose-pid",), successes=3, max_tests=4, map_tests=3, seed=5)
    first = run_experiments(config, tmp_path / "a", progress=False)
    second = run_experiments(config, tmp_path / "b", progress=False)
    for key in first.experiments:
        assert _nan_equal(first.experiments[key].rows) == _nan_equal(second.experiments[key].rows)
    assert (tmp_path / "a/experiments/pose-pid/payload/tests.csv").read_text() == (tmp_path / "b/experiments/pose-pid/payload/tests.csv").read_text()
    other = run_experiments(ReproduceConfig(controllers=("pose-pid",), successes=3, max_tests=4, map_tests=3, seed=6), tmp_path / "c", progress=False)
    assert other.experiments[("pose-pid", "waypoint")].rows[0]["d"] != first.experiments[("pose-pid", "waypoint")].rows[0]["d"]


@pytest.mark.parametrize("kwargs, field", [
    ({"successes": 0}, "successes"), ({"map_tests": -1}, "map_tests"), ({"controllers": ("pid",)}, "controllers"),
    ({"successes": 10, "max_tests": 5}, "max_tests"), ({"seed": -1}, "seed"),
])
def test_bad_reproduce_config(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ReproduceConfig(**kwargs)


def _chromium() -> str:
    """Debian's Chromium: found on PATH, else installed with apt-get where we are root."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        pytest.skip("headless Chromium is not installed and cannot be installed here (needs root and apt-get): "
                    "`apt-get install chromium` to run this check")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = subprocess.run(["apt-get", "install", "-y", "-q", "--no-install-recommends", "chromium"], env=env,
                             capture_output=True, text=True)
    if install.returncode != 0:
        update = subprocess.run(["apt-get", "update", "-q"], env=env, capture_output=True, text=True)
        install = subprocess.run(["apt-get", "install", "-y", "-q", "--no-install-recommends", "chromium"], env=env,
                                 capture_output=True, text=True)
        if install.returncode != 0:
            pytest.skip(f"could not install Chromium with apt-get: {(update.stderr + install.stderr).strip()[-300:]}")
    return shutil.which("chromium")


def test_report_renders_in_headless_chromium(tiny_report):
    browser = _chromium()
    page = tiny_report / "report.html"
    done = subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
         "--disable-background-networking", "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
        capture_output=True, text=True, timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    body = re.search(r"<body([^>]*)>", done.stdout)
    assert body, "Chromium returned no page"
    attributes = dict(re.findall(r'(data-[\w-]+)="(\d+)"', body.group(1)))
    assert attributes == {"data-figures": str(len(FIGURES)), "data-figures-decoded": str(len(FIGURES)), "data-errors": "0"}
    assert "65.8%" in done.stdout and "Waypoint experiment" in done.stdout
    assert "src=\"figures/" not in done.stdout  # figures are inline: the page stands alone


def test_retrain_pipeline_on_a_tiny_budget(tmp_path):
    """--retrain: both tunings, two runs of each learned controller, the selection, then the
    experiments flown with what was just made (the cascade over the re-tuned velocity PID)."""
    from quadrl.controllers.learned import LearnedController
    from quadrl.report.reproduce import RetrainConfig, reproduce_with_retraining

    retrain = RetrainConfig(runs=2, episodes=2, tune_iterations=2, selection_tests=2)
    config = ReproduceConfig(successes=1, max_tests=2, map_tests=2, stress_tests=0)
    meta = reproduce_with_retraining(config, retrain, tmp_path, progress=False)
    made = tmp_path / "retrain"
    for controller in ("pose-pid", "velocity-pid"):
        gains = json.loads((made / "gains" / f"{controller}.json").read_text())
        assert gains["provenance"]["iterations"] == 2
    for controller in ("fully-learned", "cascade", "fixed"):
        selection = json.loads((made / "train" / controller / "selection.json").read_text())
        assert len(selection["policies"]) == 2
        assert meta["config"]["policies"][controller] == selection["selected_policy"]
    cascade = LearnedController("cascade", meta["config"]["policies"]["cascade"])
    retuned = json.loads((made / "gains" / "velocity-pid.json").read_text())["gains"]
    assert cascade.pid.gains.gains == pytest.approx(retuned)
    assert meta["config"]["pose_gains"] == str(made / "gains" / "pose-pid.json")
    assert meta["retrain"]["runs"] == 2
    assert (tmp_path / "report.html").exists() and "training-curves.png" in meta["figures"]


def test_bad_retrain_config():
    from quadrl.report.reproduce import RetrainConfig

    with pytest.raises(ValueError, match="preset"):
        RetrainConfig(preset="slow")
    with pytest.raises(ValueError, match="runs"):
        RetrainConfig(runs=0)


def test_wilson_interval_stays_within_zero_and_one():
    for tests in (1, 2, 7, 100, 1000):
        for successes in (0, tests):
            lo, hi = wilson_interval(successes, tests)
            assert 0.0 <= lo <= successes / tests <= hi <= 1.0


def test_resume_reuses_finished_experiments_and_redoes_changed_ones(tmp_path):
    config = ReproduceConfig(controllers=("pose-pid",), successes=2, max_tests=3, map_tests=3)
    first = run_experiments(config, tmp_path, progress=False)
    marker = tmp_path / "experiments/pose-pid/payload/summary.json"
    before = marker.stat().st_mtime_ns
    (tmp_path / "experiments/pose-pid/waypoint-disturbed/summary.json").unlink()  # as if interrupted there
    again = run_experiments(config, tmp_path, progress=False, resume=True)
    assert marker.stat().st_mtime_ns == before  # reused, not flown again
    def same(a, b):  # NaN (undefined metric) equals NaN here
        return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))

    for key, result in first.experiments.items():
        for old, new in zip(result.rows, again.experiments[key].rows, strict=True):
            assert old.keys() == new.keys() and all(same(old[k], new[k]) for k in old)
        assert again.experiments[key].summary["success_rate"] == result.summary["success_rate"]
    flights = first.experiments[("pose-pid", "waypoint")].trajectories
    reloaded = again.experiments[("pose-pid", "waypoint")].trajectories
    assert [f["success"] for f in reloaded] == [f["success"] for f in flights]
    assert reloaded[0]["position"] == pytest.approx(flights[0]["position"], abs=1e-6)
    # Other gains: nothing may be reused.
    changed = ReproduceConfig(controllers=("pose-pid",), successes=2, max_tests=3, map_tests=3, pose_gains="paper-pose")
    run_experiments(changed, tmp_path, progress=False, resume=True)
    assert marker.stat().st_mtime_ns != before


def test_precise_success_stands_beside_the_papers(tiny_report):
    """A precise success is a success that ends within 0.1 m (and, waypoint, settled): its rows
    exist for every controller, and never exceed the paper's success."""
    for table, experiments in (("waypoint", ("waypoint",)), ("payload", ("payload",))):
        with open(tiny_report / "tables" / f"{table}.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        by_key = {(r["controller"], r["metric"].split(" (")[0]): r for r in rows}
        for controller in CONTROLLERS:
            label = tables.LABELS[controller]
            precise = float(by_key[(label, "precise success rate")]["ours_value"])
            assert 0.0 <= precise <= float(by_key[(label, "success rate")]["ours_value"])
            assert by_key[(label, "precise success rate")]["paper"] == "-"
            for experiment in experiments:
                folder = tiny_report / "experiments" / controller / experiment
                summary = json.loads((folder / "summary.json").read_text())
                with open(folder / "tests.csv", newline="") as f:
                    tests = list(csv.DictReader(f))
                assert summary["precise_successes"] == sum(t["precise_success"] == "True" for t in tests) <= summary["successes"]
                for t in tests:
                    if t["precise_success"] == "True":
                        assert t["success"] == "True" and float(t["final_error"]) <= 0.1
                        if experiment == "waypoint":
                            assert float(t["settling_time"]) < float(t["duration"])


def test_report_mends_what_a_researcher_asked_for(tiny_report):
    report = (tiny_report / "report.md").read_text()
    headings = re.findall(r"^## (.+)$", report, flags=re.M)
    for heading in ("Beyond the paper: waypoint experiment with disturbances", "Beyond the paper: payload course without disturbances",
                    "Training runs", "PID gains"):
        assert heading in headings
    assert "Beyond the paper's tables" not in headings  # no two experiments stacked under one heading
    disturbed = report.split("## Beyond the paper: waypoint experiment with disturbances")[1].split("\n## ")[0]
    assert "never settle" in disturbed and "12.5 s" in disturbed
    waypoint = report.split("## Waypoint experiment")[1].split("\n## ")[0]
    assert "still swinging" in waypoint and "precise success rate" in waypoint
    training = report.split("## Training\n")[1].split("\n## ")[0]
    assert "random warm-up" in training and "5000 environment steps" in training
    gains = report.split("## PID gains")[1].split("\n## ")[0]
    assert "| kp_xy | 0.8814 | 0.52 |" in gains and "figures/tuning-curves.png" in gains
    runs = report.split("## Training runs")[1].split("\n## ")[0]
    assert runs.count("| yes |") == 4  # one selected run per shipped learned controller, the adaptive one's included
    adaptive = [line for line in runs.splitlines() if line.startswith("| adaptive |")]
    budget = json.loads(shipped_policy_path("adaptive").with_suffix(".json").read_text())["env_steps"]
    assert len(adaptive) == 1 and f"| {budget} |" in adaptive[0]  # its one run, budgeted in transitions (the shipped file's)
    # Each learned controller's line says how it flies: its own file's integral constants and mirror.
    flown = {line.split("**")[1]: line for line in report.splitlines() if line.startswith("- **") and "position integral" in line}
    assert "K = 0.5 /s within 0.3 m, clipped at 0.3 m;" in flown["fully learned"] and "mirror" not in flown["fully learned"]
    assert "K = 0.5 /s within 0.6 m and slower than 0.2 m/s, clipped at 0.6 m;" in flown["adaptive"]
    assert "its three mirror images (half-turn+diagonals symmetry" in flown["adaptive"]


def _flight(test: int, success: bool, x: float, steps: int = 40) -> dict:
    position = np.zeros((steps, 3))
    position[:, 0] = x
    return {"test": test, "success": success, "dt": 0.025, "position": position, "euler": np.zeros((steps, 3)), "error": position.copy()}


def test_heatmaps_draw_successful_flights_and_failures_apart():
    from quadrl.report import figures

    flights = [_flight(0, True, -0.8), _flight(1, False, 1.5), _flight(2, True, -0.8, steps=20)]
    results = Results(experiments={("pose-pid", "payload"): EvaluationResult("pose-pid", EvaluationConfig(task="payload"), [], {}, flights)})
    data = figures.heatmap_data(results, "xy")["pose-pid"]
    assert data["succeeded"].sum() == pytest.approx(60 * 0.025) and data["failed"].sum() == pytest.approx(40 * 0.025)
    x_centres = (figures.HEATMAP_EDGES[:-1] + figures.HEATMAP_EDGES[1:]) / 2
    assert x_centres[data["succeeded"].sum(axis=0) > 0].max() < 0  # nothing of the failure at x = 1.5 m
    assert x_centres[data["failed"].sum(axis=0) > 0].min() > 1.0
    fig = figures.payload_heatmaps(results, "xy")
    titles = [ax.get_title() for ax in fig.axes]
    assert "pose PID: 2 successful" in titles and "pose PID: 1 failed" in titles


def test_figures_carry_the_band_labels_and_the_papers_result():
    from quadrl.report import figures, paper
    from quadrl.report.reproduce import read_training_runs, shipped_training_files

    flights = [_flight(0, True, 0.3)]
    results = Results(experiments={("pose-pid", "waypoint"): EvaluationResult("pose-pid", EvaluationConfig(), [], {}, flights)})
    for fig in (figures.waypoint_position(results), figures.waypoint_attitude(results)):
        for ax in fig.axes:
            bands = sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--")
            assert bands == [-figures.LINEAR_WITHIN, figures.LINEAR_WITHIN]
    results = Results(experiments={(c, e): _fake_result(c, "payload", s, 100) for c, e, s in (
        ("fixed", "payload", 80), ("fixed", "payload-undisturbed", 95), ("fully-learned", "payload", 90),
        ("fully-learned", "payload-undisturbed", 97))})
    fig = figures.fixed_vs_randomized(results, ("payload", "payload-undisturbed"))
    ours, theirs = fig.axes[0], fig.axes[1]
    assert ours.get_ylim()[0] > 0.5  # zoomed to where the rates differ
    assert ours.get_legend() is not None and ours.get_legend().get_bbox_to_anchor().x0 >= ours.bbox.x1 - 1  # outside the bars
    heights = [round(bar.get_height(), 3) for bar in theirs.patches]
    runs = paper.FIXED_VEHICLE_RUNS
    assert heights == [runs["complete_disturbed"] / runs["runs"], runs["complete_undisturbed"] / runs["runs"], 0.8, 0.95]
    curves = {"fully-learned": read_training_runs(shipped_training_files("fully-learned"))}
    fig = figures.training_curves(curves)
    assert all(ax.get_ylabel() and ax.get_xlabel() == "episode" for ax in fig.axes)
    warmup = figures.warmup_episode(curves["fully-learned"])
    assert warmup is not None and all(float(r["gradient_steps"]) == 0 for run in curves["fully-learned"] for r in run
                                      if float(r["episode"]) < warmup)
    adaptive = read_training_runs(shipped_training_files("adaptive"))
    fig = figures.adaptive_training_curves(adaptive)
    assert all(ax.get_xlabel() == "transitions collected (millions)" for ax in fig.axes)
    first = fig.axes[0].get_lines()
    assert [line.get_label().split(" (")[0] for line in first] == ["paper's vehicles, 40 Hz", "agile vehicles, 100 Hz"]
    assert first[0].get_xdata()[-1] == float(adaptive[0][-1]["env_steps"]) / 1e6


def test_parallel_run_writes_the_serial_runs_files(tmp_path):
    config = ReproduceConfig(controllers=("pose-pid",), successes=2, max_tests=3, map_tests=3, batch_size=2)
    run_experiments(config, tmp_path / "serial", progress=False, workers=1)
    run_experiments(config, tmp_path / "parallel", progress=False, workers=2)
    files = sorted(p.relative_to(tmp_path / "serial") for p in (tmp_path / "serial").rglob("*") if p.is_file())
    assert len(files) == 6 * 2 + 2  # tests.csv and summary.json per job, trajectories for two experiments
    for name in files:
        a, b = (tmp_path / "serial" / name).read_bytes(), (tmp_path / "parallel" / name).read_bytes()
        if name.name == "summary.json":  # its wall time differs; nothing else may
            a, b = (json.loads(x) for x in (a, b))
            a.pop("wall_time_s"), b.pop("wall_time_s")
        assert a == b, name


def test_the_adaptive_training_curve_says_where_a_warm_start_began(tiny_report):
    from quadrl.controllers.learned import shipped_policy_path
    from quadrl.policy.file import load_policy

    record = load_policy(shipped_policy_path("adaptive"))[1].get("warm_start")
    text = (tiny_report / "report.md").read_text()
    said = "The run was a warm start: it began at the actor of"
    if record is None:  # a shipped policy trained from a random actor says nothing of the kind
        assert said not in text
    else:
        assert f"{said} {record['policy']} (SHA-256 {record['sha256'][:12]}...)" in text
