"""Bad inputs to the controllers, their gains and their files (issue 11): each gets one clear
line naming the file or controller, the field, the value and what is allowed; never a traceback
from deep inside NumPy and never a NaN action."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs
from hypothesis.extra.numpy import arrays

from quadrl import controllers
from quadrl.controllers import PosePID, VelocityPID
from quadrl.controllers.base import Targets
from quadrl.controllers.gains import (
    GAIN_NAMES,
    GAIN_RANGE,
    TRAJECTORY_RANGES,
    PIDGains,
    gains_from_dict,
    load_gains,
    shipped_gains_names,
    shipped_gains_path,
)

PROPERTY_SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                             suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _paper(kind: str = "pose") -> dict:
    return json.loads(shipped_gains_path(f"paper-{kind}").read_text())


def _targets(n: int, changed: bool = True) -> Targets:
    return Targets(np.zeros((n, 3)), np.zeros(n), np.full(n, changed))


def _write(tmp_path, data, name="g.json") -> pathlib.Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


# ------------------------------------------------------------------------------------ gains sources


def test_gains_may_be_a_pathlib_path(tmp_path):
    data = _paper()
    data["gains"]["kp_xy"] = 0.61
    path = _write(tmp_path, data, "mine.json")
    assert controllers.load("pose-pid", gains=path).gains.kp_xy == 0.61
    assert controllers.load("pose-pid", gains=str(path)).gains.kp_xy == 0.61
    assert controllers.load("velocity-pid", gains=shipped_gains_path("paper-velocity")).gains.kp_yaw == 9.78


def test_unknown_gains_name_lists_the_shipped_ones():
    with pytest.raises(ValueError) as err:
        controllers.load("pose-pid", gains="abc")
    message = str(err.value)
    assert "no file or shipped gains named 'abc'" in message
    assert all(name in message for name in ("paper-pose", "tuned-pose", "paper-velocity", "tuned-velocity"))
    assert shipped_gains_names() == ["paper-pose", "paper-velocity", "tuned-pose", "tuned-velocity"]


@pytest.mark.parametrize("gains", ["", 3, 1.5, ["paper-pose"]])
def test_gains_of_another_type_are_refused(gains):
    with pytest.raises(ValueError, match="must be a gains file or one of the shipped gains"):
        controllers.load("pose-pid", gains=gains)


def test_shipped_gains_names_cannot_reach_other_files():
    with pytest.raises(ValueError, match="no shipped gains named"):
        shipped_gains_path("../policies/cascade")


def test_a_directory_is_not_a_gains_file(tmp_path):
    with pytest.raises(ValueError, match=f"gains file {tmp_path} is a directory"):
        controllers.load("pose-pid", gains=tmp_path)


# ----------------------------------------------------------------------------------- gains values


@pytest.mark.parametrize(
    "field,value,fragment",
    [
        ("kp_xy", "1.5", "gain kp_xy = '1.5' must be a number in [0, 10], not str"),
        ("kp_xy", 1e300, "gain kp_xy = 1e+300 must be a number in [0, 10]"),
        ("kd_z", True, "gain kd_z = True must be a number in [0, 10], not bool"),
        ("ki_rp", float("nan"), "gain ki_rp = nan must be a number in [0, 10]"),
        ("kp_z", -1.0, "gain kp_z = -1.0 must be a number in [0, 10]"),
        ("kp_z", 10.5, "gain kp_z = 10.5 must be a number in [0, 10]"),
        ("kp_z", None, "gain kp_z = None must be a number in [0, 10], not NoneType"),
        ("kp_z", [1.0, 2.0], "gain kp_z = [1.0, 2.0] must be a number in [0, 10], not list"),
        ("kp_z", 10**400, "must be a number in [0, 10]"),
    ],
)
def test_bad_gain_values_name_file_field_value_and_range(tmp_path, field, value, fragment):
    data = _paper()
    data["gains"][field] = value
    path = _write(tmp_path, data)
    with pytest.raises(ValueError) as err:
        controllers.load("pose-pid", gains=path)
    assert str(err.value).startswith(f"gains file {path}: ")
    assert fragment in str(err.value)


@pytest.mark.parametrize(
    "mutate,fragment",
    [
        (lambda d: d["trajectory"].update(T_e=0.5), "trajectory T_e = 0.5 must be a number in [1, 10] s"),
        (lambda d: d["trajectory"].update(T_e=11.0), "trajectory T_e = 11.0 must be a number in [1, 10] s"),
        (lambda d: d["trajectory"].update(r_t=-0.1), "trajectory r_t = -0.1 must be a number in [0, 0.5]"),
        (lambda d: d["trajectory"].update(r_t="0.3"), "trajectory r_t = '0.3' must be a number in [0, 0.5], not str"),
        (lambda d: d["trajectory"].update(x=1.0), "unknown trajectory parameter(s) ['x']"),
        (lambda d: d["trajectory"].pop("T_e"), "missing trajectory parameter(s) ['T_e']"),
        (lambda d: d.update(trajectory=[10.0, 0.3]), "'trajectory' = [10.0, 0.3] must be an object with ['T_e', 'r_t']"),
        (lambda d: d["gains"].pop("kd_yaw"), "missing gain(s) ['kd_yaw']"),
        (lambda d: d["gains"].update(kq=1.0), "unknown gain(s) ['kq']"),
        (lambda d: d.update(gains=[1.0] * 12), "'gains' = [1.0, 1.0"),
        (lambda d: d.update(comment="hi"), "unknown field(s) ['comment']"),
        (lambda d: d.update(controller=None), "controller = None must be one of ['pose-pid', 'velocity-pid']"),
        (lambda d: d.update(provenance="paper"), "'provenance' must be an object"),
    ],
)
def test_bad_gains_fields(tmp_path, mutate, fragment):
    data = _paper()
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(ValueError) as err:
        load_gains(path)
    assert str(err.value).startswith(f"gains file {path}: ") and fragment in str(err.value)


def test_velocity_gains_have_no_trajectory(tmp_path):
    data = _paper("velocity")
    data["trajectory"] = {"T_e": 10.0, "r_t": 0.3}
    with pytest.raises(ValueError, match="the velocity PID has no trajectory"):
        load_gains(_write(tmp_path, data))


@pytest.mark.parametrize(
    "content,fragment",
    [
        ("", "is empty"),
        ("  \n", "is empty"),
        ('{"controller": "pose-pid", "gains": {', "is not valid JSON"),
        (b"\xff\xfe\x00\x01", "is not UTF-8 text"),
        ("[1, 2, 3]", "expected a JSON object"),
        ("null", "expected a JSON object"),
    ],
)
def test_unreadable_gains_files_say_what_is_wrong(tmp_path, content, fragment):
    path = tmp_path / "g.json"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ValueError) as err:
        controllers.load("pose-pid", gains=path)
    assert str(err.value).startswith(f"gains file {path}") and fragment in str(err.value)


def test_per_vehicle_gains_must_match_the_batch():
    data = _paper()
    gains = {k: np.full(3, v) for k, v in data["gains"].items()}
    pid = PosePID(PIDGains("pose-pid", gains, data["trajectory"]))
    pid.reset(3, 0.025)  # one value per vehicle: fine
    with pytest.raises(ValueError, match="holds 3 per-vehicle values but reset"):
        pid.reset(4, 0.025)
    with pytest.raises(ValueError, match=r"gain kp_xy\[1\] = nan"):
        PIDGains("pose-pid", {**gains, "kp_xy": np.array([1.0, np.nan, 1.0])}, data["trajectory"])


# ---------------------------------------------------------------------------------- controller misuse


def test_unknown_keyword_lists_the_accepted_ones():
    with pytest.raises(ValueError, match="controller 'pose-pid' takes no keyword gain; it accepts gains"):
        controllers.load("pose-pid", gain="paper-pose")
    with pytest.raises(ValueError, match="controller 'hover' takes no keyword gains; it accepts none"):
        controllers.load("hover", gains="paper-pose")
    with pytest.raises(ValueError, match="controller 'cascade' takes no keyword gains, seed; it accepts policy"):
        controllers.load("cascade", gains="x", seed=1)
    with pytest.raises(ValueError, match="controller 'lqr' is unknown"):
        controllers.load("lqr")


def _pids():
    return [PosePID("paper-pose"), VelocityPID("paper-velocity")]


@pytest.mark.parametrize("pid", _pids(), ids=lambda p: p.name)
def test_act_refuses_another_batch_size_than_reset(pid):
    pid.reset(4, 0.025)
    assert pid.act(np.zeros((4, 12)), _targets(4)).shape == (4, 4)
    with pytest.raises(ValueError, match=rf"{pid.name}: got a batch of 5 observations after reset\(4, dt\)"):
        pid.act(np.zeros((5, 12)), _targets(5, False))


@pytest.mark.parametrize("pid", _pids(), ids=lambda p: p.name)
@pytest.mark.parametrize(
    "obs,fragment",
    [
        (np.zeros((2, 11)), r"must have shape \(N, 12\)"),
        (np.zeros(12), r"must have shape \(N, 12\)"),
        (np.full((2, 12), np.nan), r"observation \[0, 0\] = .*nan.* is not finite"),
        (np.where(np.eye(2, 12, 3) > 0, np.inf, 0.0), r"observation \[0, 3\] = .*inf.* is not finite"),
        ("abc", "observations must be numbers"),
        ([[0.0] * 12, [0.0] * 11], "observations must be numbers"),
    ],
    ids=["11-wide", "1-D", "nan", "inf", "string", "ragged"],
)
def test_act_refuses_bad_observations(pid, obs, fragment):
    pid.reset(2, 0.025)
    with pytest.raises(ValueError, match=fragment):
        pid.act(obs, _targets(2))


@pytest.mark.parametrize("pid", _pids(), ids=lambda p: p.name)
def test_act_before_reset_and_bad_reset(pid):
    with pytest.raises(RuntimeError, match=r"call reset\(n, dt\) before the first step"):
        pid.act(np.zeros((1, 12)), _targets(1))
    for n, dt, fragment in [(0, 0.025, "n must be an integer >= 1"), (2.5, 0.025, "n must be an integer >= 1"),
                            (2, 0.0, "dt must be a finite number of seconds > 0"), (2, np.nan, "dt must be a finite")]:
        with pytest.raises(ValueError, match=fragment):
            pid.reset(n, dt)


@pytest.mark.parametrize("pid", _pids(), ids=lambda p: p.name)
def test_observations_that_overflow_the_pid_are_refused_not_turned_into_nan(pid):
    pid.reset(1, 0.025)
    obs = np.zeros((1, 12))
    obs[0, 4] = 1.7e308  # a body velocity near the float range: finite, but the PID terms overflow
    with pytest.raises(ValueError, match="the observation of vehicle 0 is too large to control"), np.errstate(all="ignore"):
        for step in range(2):
            pid.act(obs, _targets(1, step == 0))


def test_bad_targets_and_setpoints_are_refused():
    pid = PosePID("paper-pose")
    pid.reset(2, 0.025)
    with pytest.raises(ValueError, match=r"targets.position must have shape \(2, 3\)"):
        pid.act(np.zeros((2, 12)), Targets(np.zeros((3, 3)), np.zeros(2), np.ones(2, bool)))
    with pytest.raises(ValueError, match=r"targets.yaw\[1\] = .*nan.* is not finite"):
        pid.act(np.zeros((2, 12)), Targets(np.zeros((2, 3)), np.array([0.0, np.nan]), np.ones(2, bool)))
    with pytest.raises(ValueError, match="targets must be a Targets"):
        pid.act(np.zeros((2, 12)), None)
    vel = VelocityPID("paper-velocity")
    vel.reset(2, 0.025)
    with pytest.raises(ValueError, match=r"velocity setpoints must have shape \(2, 3\)"):
        vel.track(np.zeros((2, 12)), np.zeros((2, 2)), np.zeros(2), _targets(2, False))
    with pytest.raises(ValueError, match=r"yaw-rate setpoints\[0\] = .*inf"):
        vel.track(np.zeros((2, 12)), np.zeros((2, 3)), np.array([np.inf, 0.0]), _targets(2, False))


# --------------------------------------------------------------------------------------- properties

_ANY_VALUE = hs.one_of(
    hs.none(), hs.booleans(), hs.integers(-(10**6), 10**6), hs.integers(min_value=10**20, max_value=10**30),
    hs.floats(allow_nan=True, allow_infinity=True), hs.floats(0.0, 12.0), hs.text(max_size=5),
    hs.lists(hs.floats(0.0, 1.0), max_size=3), hs.dictionaries(hs.text(max_size=3), hs.integers(), max_size=2),
)
_FIELDS = hs.sampled_from([("gains", k) for k in GAIN_NAMES] + [("trajectory", "T_e"), ("trajectory", "r_t"),
                          ("trajectory", "x"), ("gains", "kq"), ("top", "controller"), ("top", "gains"),
                          ("top", "trajectory"), ("top", "provenance"), ("top", "extra")])
_EDITS = hs.lists(hs.tuples(_FIELDS, hs.one_of(_ANY_VALUE, hs.just("<delete>"))), max_size=3)


def _edited(kind: str, edits) -> dict:
    data = _paper(kind)
    for (table, key), value in edits:
        target = data if table == "top" else data.get(table)
        if not isinstance(target, dict):
            continue
        if value == "<delete>":
            target.pop(key, None)
        else:
            target[key] = value
    return data


def _assert_flies(gains: PIDGains) -> None:
    """Valid gains: within the bounds, and a PID built from them gives finite actions in [-1, 1]."""
    for value in gains.gains.values():
        assert GAIN_RANGE[0] <= value <= GAIN_RANGE[1]
    for name, value in gains.trajectory.items():
        assert TRAJECTORY_RANGES[name][0] <= value <= TRAJECTORY_RANGES[name][1]
    pid = (PosePID if gains.controller == "pose-pid" else VelocityPID)(gains)
    pid.reset(2, 0.025)
    obs = np.tile(np.linspace(-0.5, 0.5, 12), (2, 1))
    for step in range(3):
        action = pid.act(obs, _targets(2, step == 0))
        assert action.shape == (2, 4) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)


@PROPERTY_SETTINGS
@given(kind=hs.sampled_from(["pose", "velocity"]), edits=_EDITS)
def test_any_gains_dict_is_valid_or_one_clear_line(kind, edits):
    data = _edited(kind, edits)
    try:
        gains = gains_from_dict(data, where="the test's gains")
    except ValueError as err:
        message = str(err)
        assert message.startswith("the test's gains: ") and "\n" not in message and len(message) < 400
        return
    _assert_flies(gains)


@PROPERTY_SETTINGS
@given(kind=hs.sampled_from(["pose", "velocity"]), edits=_EDITS)
def test_any_gains_file_is_valid_or_one_clear_line(tmp_path, kind, edits):
    path = _write(tmp_path, json.dumps(_edited(kind, edits)))
    try:
        gains = controllers.load(f"{kind}-pid", gains=path).gains
    except ValueError as err:
        message = str(err)
        assert "\n" not in message and (message.startswith(f"gains file {path}") or "cannot drive" in message)
        return
    _assert_flies(gains)


@PROPERTY_SETTINGS
@given(
    reset_n=hs.integers(1, 4),
    obs=arrays(np.float64, hs.tuples(hs.integers(0, 5), hs.sampled_from([11, 12, 13])),
               elements=hs.one_of(hs.floats(-1e3, 1e3), hs.floats(allow_nan=True, allow_infinity=True),
                                  hs.sampled_from([np.nan, np.inf, -np.inf, 1.7e308, -1.7e308]))),
    kind=hs.sampled_from(["pose-pid", "velocity-pid"]),
)
def test_any_observation_gives_finite_actions_or_one_clear_line(reset_n, obs, kind):
    pid = controllers.load(kind, gains=f"paper-{kind.split('-')[0]}")
    pid.reset(reset_n, 0.025)
    try:
        action = pid.act(obs, _targets(reset_n))
    except ValueError as err:
        assert str(err).startswith(f"{kind}: ") and "\n" not in str(err)
        assert obs.shape != (reset_n, 12) or not np.all(np.isfinite(obs)) or "too large to control" in str(err)
        return
    assert obs.shape == (reset_n, 12) and np.all(np.isfinite(obs))
    assert action.shape == (reset_n, 4) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
