"""CMA-ES tuning: bounds mapping, fitness rules, a short run, resume after interruption."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst

from quadrl.controllers.gains import load_gains
from quadrl.tune import cmaes, fitness
from quadrl.tune.cmaes import TuneConfig, bounds, start_values, to_search, to_values, tune


@settings(max_examples=200, deadline=None)
@given(hst.lists(hst.floats(-1e6, 1e6, allow_nan=False), min_size=14, max_size=14))
def test_cosine_mapping_stays_within_bounds(x):
    lower, upper = bounds("pose-pid")
    values = to_values(np.array(x), lower, upper)
    assert np.all(values >= lower - 1e-12) and np.all(values <= upper + 1e-12)


def test_bounds_match_spec():
    lower, upper = bounds("pose-pid")
    names = cmaes.search_names("pose-pid")
    lo = dict(zip(names, lower))
    hi = dict(zip(names, upper))
    assert (lo["kp_xy"], lo["kp_z"], lo["kp_rp"], lo["kp_yaw"], lo["ki_z"], lo["kd_yaw"]) == (0.1, 0.5, 1.0, 0.5, 0.0, 0.0)
    assert (lo["T_e"], hi["T_e"], lo["r_t"], hi["r_t"]) == (1.0, 10.0, 0.0, 0.5)
    assert all(hi[k] == 10.0 for k in names[:12])
    vlo = dict(zip(cmaes.search_names("velocity-pid"), bounds("velocity-pid")[0]))
    assert vlo["kp_yaw"] == 5.0 and len(vlo) == 12


def test_mapping_round_trip():
    lower, upper = bounds("pose-pid")
    values = start_values("pose-pid")
    np.testing.assert_allclose(to_values(to_search(values, lower, upper), lower, upper), values, atol=1e-12)
    np.testing.assert_allclose(to_values(to_search(np.full(12, 5.0), *bounds("velocity-pid")), *bounds("velocity-pid")), 5.0)


def test_the_shipped_gains_score_their_recorded_fitness_to_the_last_bit():
    # The tuning fitness flies through the shared flight loop (quadrl.envs.flight); the shipped
    # tuned gains must still score exactly what their tuning run recorded.
    from quadrl.controllers.gains import GAIN_NAMES, TRAJECTORY_NAMES, shipped_gains_path

    gains = load_gains(shipped_gains_path("tuned-pose"))
    values = np.array([[gains.gains[k] for k in GAIN_NAMES] + [gains.trajectory[k] for k in TRAJECTORY_NAMES]])
    assert gains.provenance["vehicles"] == 100
    assert fitness.pose_fitness(values, fitness.evaluation_set(100))[0] == gains.provenance["best_fitness"]


def test_soft_clip():
    np.testing.assert_allclose(fitness.soft_clip([0.0, 150.0, 200.0, 209.0, 300.0]), [0.0, 150.0, 200.0, 203.0, 210.0])


def test_a_crash_scores_80_and_a_good_flight_little():
    eval_set = fitness.evaluation_set(6)
    lower, upper = bounds("pose-pid")
    scores = fitness.pose_scores(np.stack([upper, start_values("pose-pid")]), eval_set)
    assert np.all(scores[0] == 80.0)  # every gain at its upper bound crashes every vehicle
    assert np.all(scores[1] < 1.0)  # the recorded hand-tuned start completes the task
    paper = load_gains(cmaes_path("paper-pose")).vector()
    assert fitness.pose_fitness(paper[None], eval_set)[0] < 1.0


def cmaes_path(name):
    from quadrl.controllers.gains import shipped_gains_path

    return shipped_gains_path(name)


def test_hand_tuned_start_completes_the_waypoint_task_on_every_evaluation_vehicle():
    scores = fitness.pose_scores(start_values("pose-pid")[None], fitness.evaluation_set(100))
    assert np.all(scores < 80.0)


def test_velocity_schedule_and_error():
    velocity, yaw_rate = fitness.velocity_schedule(1 / 40)
    assert velocity.shape == (1600, 3) and yaw_rate.shape == (1600,)
    assert velocity[0, 0] == 1.0 and velocity[200, 1] == 1.0 and velocity[400, 2] == 1.0 and yaw_rate[600] == 1.0
    assert velocity[800, 0] == -1.0 and yaw_rate[1599] == -1.0
    eval_set = fitness.evaluation_set(4)
    tuned = load_gains(cmaes_path("tuned-velocity")).vector()
    errors = fitness.velocity_errors(np.stack([tuned, start_values("velocity-pid")]), eval_set)
    # Perfect tracking is impossible (each step change costs a transient), so e > 0; the tuned
    # gains track well (measured 6-12 on these vehicles), far under the soft-clip knee, and far
    # better than the all-5.0 start (460-1200: its z loop oscillates).
    assert np.all(errors > 1.0) and np.all(errors[0] < 20.0) and np.all(errors[1] > 10 * errors[0])


def _short(**kw):
    return TuneConfig(**{"controller": "pose-pid", "iterations": 4, "seed": 3, "vehicles": 3, "popsize": 4, "checkpoint_every": 1, "workers": 1, **kw})


def test_short_tuning_improves_and_writes_a_loadable_gains_file(tmp_path):
    out = tmp_path / "pose.json"
    gains = tune(_short(iterations=6), out, progress=False)
    loaded = load_gains(out)
    assert loaded.gains == pytest.approx(gains.gains)
    assert loaded.provenance["iterations"] == 6 and loaded.provenance["seed"] == 3
    log = np.genfromtxt(cmaes.log_path(out), delimiter=",", names=True)
    assert log["best_so_far"][-1] <= log["best"][0]
    assert log["best_so_far"][-1] < np.median(log["median"])
    assert loaded.provenance["best_fitness"] == pytest.approx(log["best_so_far"][-1])
    assert np.all(np.diff(log["best_so_far"]) <= 0)


def test_resume_after_interruption_matches_an_uninterrupted_run(tmp_path, monkeypatch):
    reference = tune(_short(), tmp_path / "a.json", progress=False)

    calls = {"n": 0}
    real = cmaes.PopulationScorer.__call__

    def interrupted(self, values):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # as if the user pressed Ctrl-C in iteration 3
        return real(self, values)

    monkeypatch.setattr(cmaes.PopulationScorer, "__call__", interrupted)
    with pytest.raises(KeyboardInterrupt):
        tune(_short(), tmp_path / "b.json", progress=False)
    assert not (tmp_path / "b.json").exists()
    monkeypatch.setattr(cmaes.PopulationScorer, "__call__", real)
    resumed = tune(_short(), tmp_path / "b.json", resume=True, progress=False)
    assert resumed.gains == reference.gains and resumed.trajectory == reference.trajectory
    log_a = cmaes.log_path(tmp_path / "a.json").read_text().splitlines()
    log_b = cmaes.log_path(tmp_path / "b.json").read_text().splitlines()
    assert [line.split(",")[:5] for line in log_a] == [line.split(",")[:5] for line in log_b]


def test_resume_errors(tmp_path):
    with pytest.raises(ValueError, match="no checkpoint"):
        tune(_short(), tmp_path / "c.json", resume=True, progress=False)
    tune(_short(iterations=1), tmp_path / "c.json", progress=False)
    with pytest.raises(ValueError, match="seed"):
        tune(_short(seed=4), tmp_path / "c.json", resume=True, progress=False)


@pytest.mark.parametrize("kw,fragment", [({"controller": "lqr"}, "controller"), ({"iterations": 0}, "iterations"), ({"seed": 0}, "seed"), ({"popsize": 1}, "popsize")])
def test_bad_tune_configs(kw, fragment):
    with pytest.raises(ValueError, match=fragment):
        _short(**kw)


def test_tune_command_writes_gains_log_and_figure(tmp_path, capsys):
    from quadrl.cli import main

    out = tmp_path / "v.json"
    rc = main(["tune", "velocity-pid", "--iterations", "2", "--vehicles", "2", "--popsize", "3", "--workers", "1", "--seed", "2", "--out", str(out), "--quiet"])
    assert rc == 0
    assert load_gains(out).controller == "velocity-pid"
    assert cmaes.log_path(out).exists() and (tmp_path / "v.fitness.png").stat().st_size > 1000
    assert "best fitness" in capsys.readouterr().out
    assert main(["tune", "velocity-pid", "--iterations", "2", "--out", str(tmp_path / "w.json"), "--resume", "--quiet"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
