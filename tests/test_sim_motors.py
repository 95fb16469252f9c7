"""Motor commands (normalized mapping, saturation, delay filter) and sensor noise (SPEC 1, 4)."""

from __future__ import annotations

import numpy as np
import pytest

from quadrl.sim import MotorDelay, SensorNoise, normalized_to_rpm, rpm_to_normalized, saturate_rpm
from quadrl.sim.motors import MOTOR_DELAY_BLEND
from quadrl.sim.sensors import SENSOR_NOISE_STD


def test_normalized_mapping():
    # Omega = 5323 (1 + a): -1 is off, 0 the fixed vehicle's hover, +1 the 10646 RPM limit.
    np.testing.assert_array_equal(normalized_to_rpm([-1.0, 0.0, 1.0, 0.5]), [0.0, 5323.0, 10646.0, 7984.5])
    a = np.random.default_rng(0).uniform(-1, 1, (100, 4))
    np.testing.assert_allclose(rpm_to_normalized(normalized_to_rpm(a)), a, atol=1e-15)


def test_out_of_range_actions_are_clipped():
    np.testing.assert_array_equal(normalized_to_rpm([3.0, -3.0, 1.0 + 1e-9, -1e300]), normalized_to_rpm([1.0, -1.0, 1.0, -1.0]))
    np.testing.assert_array_equal(saturate_rpm(np.array([-5.0, 2e4, 5000.0])), [0.0, 10646.0, 5000.0])


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nonfinite_action_raises(bad):
    with pytest.raises(ValueError) as info:
        normalized_to_rpm(np.array([[0.0, 0.1, bad, 0.2]]))
    msg = str(info.value)
    assert "action[0, 2]" in msg and "finite" in msg


def test_motor_delay_step_response():
    assert MOTOR_DELAY_BLEND == 0.5
    delay = MotorDelay(3)
    old = np.array([[5000.0] * 4, [4000.0] * 4, [3000.0, 3100.0, 3200.0, 3300.0]])
    delay.reset(slice(None), old)
    new = np.array([[6000.0] * 4, [4000.0] * 4, [9000.0, 0.0, 3200.0, 10000.0]])
    for k in range(1, 12):
        out = delay(new)
        # Omega_bar_k = new + (old - new) 0.5^k, i.e. the step followed as 1 - 0.5^k.
        np.testing.assert_allclose(out, old + (new - old) * (1.0 - 0.5**k), rtol=1e-14, atol=1e-9)
    out[:] = -1.0  # the returned array is a copy, not the filter memory
    assert delay(new)[0, 0] > 5999.0


def test_motor_delay_reset_one_vehicle():
    delay = MotorDelay(2)
    delay.reset(slice(None), 1000.0)
    delay(np.full((2, 4), 2000.0))  # both at 1500
    delay.reset(1, np.full(4, 4000.0))
    out = delay(np.full((2, 4), 2000.0))
    np.testing.assert_allclose(out[0], 1750.0)
    np.testing.assert_allclose(out[1], 3000.0)


@pytest.mark.parametrize("blend", [0.0, -0.5, 1.5])
def test_motor_delay_rejects_bad_blend(blend):
    with pytest.raises(ValueError, match="blend"):
        MotorDelay(1, blend)


def test_sensor_noise_statistics():
    assert SENSOR_NOISE_STD == 0.05
    n = 200_000
    rng = np.random.default_rng(60)
    obs = np.zeros((n, 12), dtype=np.float32) + np.arange(12, dtype=np.float32)
    noisy = SensorNoise()(obs, rng)
    assert noisy.dtype == np.float32 and noisy.shape == obs.shape
    noise = (noisy - obs).astype(np.float64)
    # Per component, n draws: the sample mean has standard error 0.05 / sqrt(n) = 1.1e-4 and the
    # sample std 0.05 / sqrt(2 n) = 7.9e-5. Five standard errors: a false failure over 12
    # components has probability ~1e-5. (float32 rounding of values up to 11 adds < 1e-6.)
    mean_tol = 5 * 0.05 / np.sqrt(n)
    std_tol = 5 * 0.05 / np.sqrt(2 * n)
    assert np.abs(noise.mean(axis=0)).max() < mean_tol
    assert np.abs(noise.std(axis=0) - 0.05).max() < std_tol
    # Independent across components and steps: correlations are O(1/sqrt(n)) = 2e-3.
    corr = np.corrcoef(noise[:, :4].T)
    assert np.abs(corr - np.eye(4)).max() < 5 / np.sqrt(n)
    again = SensorNoise()(obs[:1000], rng) - obs[:1000]
    assert not np.allclose(again, noise[:1000])


def test_sensor_noise_reproducible_and_zero_std():
    obs = np.ones((5, 12), dtype=np.float32)
    a = SensorNoise()(obs, np.random.default_rng(1))
    b = SensorNoise()(obs, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(SensorNoise(0.0)(obs, np.random.default_rng(1)), obs)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="std"):
            SensorNoise(bad)
