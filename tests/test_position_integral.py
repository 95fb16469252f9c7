"""The learned controllers' position integral: its closed form, its use by the controller, and
what it is for (no steady-state offset on vehicles other than the fixed one)."""

from __future__ import annotations

import numpy as np
import pytest

from quadrl import controllers
from quadrl.controllers.learned import LearnedController, blocked_deterministic
from quadrl.envs.observation import BODY_VEL, E_POS, OBS_SIZE
from quadrl.eval.protocol import EvaluationConfig, evaluate
from quadrl.policy.integral import (DEFAULT_INTEGRAL, POSITION_INTEGRAL_GAIN, POSITION_INTEGRAL_LIMIT_M,
                                   POSITION_INTEGRAL_RADIUS_M, IntegralSettings, PositionIntegral)


def obs_with_error(*errors) -> np.ndarray:
    obs = np.zeros((len(errors), OBS_SIZE))
    obs[:, E_POS] = errors
    return obs


def test_the_integral_is_the_clipped_sum_of_the_error_inside_the_radius():
    dt = 0.025
    integral = PositionIntegral(3, dt)
    near, far, low = (0.1, -0.2, 0.05), (0.0, 0.0, POSITION_INTEGRAL_RADIUS_M + 0.01), (0.0, 0.0, -0.29)
    obs = obs_with_error(near, far, low)
    for _ in range(40):
        shifted = integral.shift(obs)
    np.testing.assert_allclose(integral.value[0], 40 * np.array(near) * POSITION_INTEGRAL_GAIN * dt, rtol=1e-12)
    np.testing.assert_array_equal(integral.value[1], 0.0)  # outside the radius nothing winds up
    np.testing.assert_allclose(shifted[0, E_POS], np.array(near) + integral.value[0], rtol=1e-6)
    assert shifted.dtype == np.float32
    np.testing.assert_array_equal(shifted[:, 3:], obs[:, 3:])
    for _ in range(200):  # 240 steps of -0.29 m: -0.87 m s before the clip
        integral.shift(obs)
    assert integral.value[2, 2] == -POSITION_INTEGRAL_LIMIT_M
    integral.reset([0])
    np.testing.assert_array_equal(integral.value[0], 0.0)
    assert integral.value[2, 2] == -POSITION_INTEGRAL_LIMIT_M


def test_the_speed_condition_winds_up_only_at_rest():
    """With S set, a vehicle inside R but faster than S (on its way in) winds nothing up; at S
    exactly, and slower, it integrates as without the condition. Without S (the default, and every
    policy file that records none) speed does not matter."""
    dt, error = 0.025, (0.2, -0.1, 0.05)
    obs = obs_with_error(error, error, error, error)
    obs[:, BODY_VEL] = [(0.3, 0.0, 0.0), (0.0, 0.12, 0.16), (0.05, 0.0, 0.0), (1.0, 1.0, 1.0)]  # |u| 0.3, 0.2, 0.05, 1.7
    gated = PositionIntegral(4, dt, IntegralSettings(speed_m_s=0.2))
    plain = PositionIntegral(4, dt)
    for _ in range(10):
        gated.shift(obs)
        plain.shift(obs)
    step = 10 * np.array(error) * POSITION_INTEGRAL_GAIN * dt
    np.testing.assert_array_equal(gated.value[[0, 3]], 0.0)
    np.testing.assert_allclose(gated.value[[1, 2]], [step, step], rtol=1e-12)
    np.testing.assert_allclose(plain.value, [step] * 4, rtol=1e-12)


def test_the_speed_condition_is_optional_and_checked():
    """None (the default) is no condition and is not written into a policy file's metadata, so
    the files and exports of the policies without one stay as they were; a bad S is one line."""
    assert DEFAULT_INTEGRAL.speed_m_s is None and "speed_m_s" not in DEFAULT_INTEGRAL.to_dict()
    gated = IntegralSettings(radius_m=0.6, limit_m=0.6, speed_m_s=0.2)
    assert gated.to_dict() == {"gain_per_s": POSITION_INTEGRAL_GAIN, "radius_m": 0.6, "limit_m": 0.6, "speed_m_s": 0.2}
    assert IntegralSettings.from_metadata({"position_integral": gated.to_dict()}) == gated
    assert IntegralSettings.from_metadata({"position_integral": {"speed_m_s": None}}) == DEFAULT_INTEGRAL
    for bad in (0.0, -0.2, 11.0, float("nan"), "slow", True):
        with pytest.raises(ValueError) as err:
            IntegralSettings(speed_m_s=bad)
        assert str(err.value) == f"position_integral.speed_m_s = {bad!r} must be a number in (0, 10] (or null: none)"


@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), "0.025"])
def test_a_bad_control_period_is_refused(bad):
    with pytest.raises(ValueError, match="dt"):
        PositionIntegral(1, bad)


def test_the_controller_reads_the_shifted_observation_and_can_fly_without_it():
    with_integral = controllers.load("fully-learned")
    without = controllers.load("fully-learned", integral=False)
    assert with_integral.use_integral and not without.use_integral
    obs = obs_with_error((0.05, -0.02, 0.1), (0.5, 0.5, 0.5))
    with_integral.reset(2, 0.025)
    without.reset(2, 0.025)
    expected = blocked_deterministic(with_integral.actor, PositionIntegral(2, 0.025).shift(obs))
    targets = None
    np.testing.assert_array_equal(with_integral.act(obs, targets), expected)
    np.testing.assert_array_equal(without.act(obs, targets), blocked_deterministic(without.actor, obs))
    with pytest.raises(ValueError, match="integral = 'no' must be True or False"):
        LearnedController("fully-learned", integral="no")


@pytest.mark.parametrize("name", ["fully-learned", "fixed"])
def test_the_integral_removes_the_steady_state_offset(name):
    """32 waypoint flights (seed 5, one the constants were not chosen on): the network alone
    settles centimetres off the target; with the integral, under a centimetre."""
    config = EvaluationConfig(task="waypoint", successes=32, max_tests=32, seed=5)
    static = evaluate(controllers.load(name, integral=False), config, progress=False).summary
    integral = evaluate(controllers.load(name), config, progress=False).summary
    assert static["vertical_error_mean"] > 0.02 and integral["vertical_error_mean"] < 0.01, (static, integral)
    assert integral["horizontal_error_mean"] < 0.01 < static["horizontal_error_mean"], (static, integral)
    assert integral["success_rate"] == 1.0


def test_a_policy_file_can_record_its_own_constants(tmp_path):
    """``position_integral`` in a policy file's metadata: the controller integrates with its R, L,
    K (an offset of 0.45 m, outside the default radius, winds up with R = 0.6); a bad one is one
    line naming the file and the field, before anything flies."""
    from quadrl.policy.file import load_policy, save_policy
    from quadrl.policy.integral import DEFAULT_INTEGRAL, IntegralSettings

    actor, meta = controllers.load("fully-learned").actor, dict(controllers.load("fully-learned").metadata)
    kept = {k: v for k, v in meta.items() if k not in ("format", "version", "obs_dim", "act_dim")}
    wide = IntegralSettings(radius_m=0.6, limit_m=0.6)
    save_policy(tmp_path / "wide.safetensors", actor, {**kept, "position_integral": wide.to_dict()})
    controller = LearnedController("fully-learned", tmp_path / "wide.safetensors")
    assert controller.integral_settings == wide and LearnedController("fully-learned").integral_settings == DEFAULT_INTEGRAL
    obs = obs_with_error((0.45, 0.0, 0.0))
    controller.reset(1, 0.025)
    for _ in range(200):
        controller.act(obs, None)
    assert controller.integral.value[0, 0] == 0.6  # wound up to its own limit
    default = PositionIntegral(1, 0.025)
    for _ in range(200):
        default.shift(obs)
    assert default.value[0, 0] == 0.0  # outside R = 0.3 m nothing winds up

    for bad, says in (({"radius_m": 0.0}, "position_integral.radius_m = 0.0 must be a number in (0, 2]"),
                      ({"limit_m": "wide"}, "position_integral.limit_m = 'wide'"),
                      ({"gain_per_s": 20.0}, "position_integral.gain_per_s = 20.0 must be a number in (0, 10]"),
                      ({"radius": 0.6}, "unknown field(s) ['radius']"), ([0.6], "must be an object")):
        path = tmp_path / "bad.safetensors"
        with pytest.raises(ValueError, match="position_integral") as err:
            save_policy(path, actor, {**kept, "position_integral": bad})
        assert says in str(err.value) and "\n" not in str(err.value)
        assert not path.exists()  # never written
    with pytest.raises(ValueError, match=r"radius_m = 3.0 must be a number in \(0, 2\]"):
        IntegralSettings(radius_m=3.0)
    with pytest.raises(ValueError, match="gain_per_s = inf"):
        IntegralSettings(gain_per_s=float("inf"))
    assert load_policy(tmp_path / "wide.safetensors")[1]["position_integral"] == wide.to_dict()
