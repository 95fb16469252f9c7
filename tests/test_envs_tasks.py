"""The tasks' rules on hand-built states and scripted flights."""

import gymnasium
import numpy as np
import pytest

from quadrl.controllers.base import Targets
from quadrl.controllers.pose_pid import PosePID
from quadrl.envs import PayloadCourseTask
from quadrl.envs.core import CRASH_REWARD
from quadrl.sim import state as st
from quadrl.sim.motors import normalized_to_rpm
from quadrl.sim.vehicle import HOVER_RPM_FIXED

FIXED = {"d": 10.0, "r": 0.1, "L": 0.3, "m": 1.2}


def make(env_id, **kwargs):
    return gymnasium.make(env_id, **kwargs).unwrapped


def test_reward_on_hand_built_state():
    env = make("quadrl/Waypoint-v0", mode="experiment")
    env.reset(seed=0, options={"vehicle": FIXED, "position": [0.3, -0.4, 0.5], "euler": [0.1, -0.2, 0.4]})
    obs, reward, term, trunc, _ = env.step(np.zeros(4))
    expected = -(1.0 * np.linalg.norm(obs[0:3]) + 0.1 * np.linalg.norm(obs[4:6]) + 0.5 * abs(obs[3]))
    assert reward == pytest.approx(expected, rel=1e-6)
    assert reward == pytest.approx(-(np.linalg.norm([0.3, -0.4, 0.5]) + 0.1 * np.hypot(0.1, 0.2) + 0.5 * 0.4), abs=2e-3)
    assert not term and not trunc


@pytest.mark.parametrize("where,failure", [("bounds", "out_of_bounds"), ("tilt", "tilt")])
def test_termination_on_hand_built_state(where, failure):
    env = make("quadrl/Waypoint-v0", mode="experiment")
    env.reset(seed=0, options={"vehicle": FIXED})
    state = env.core.sim.state
    if where == "bounds":
        state[0, st.POS] = [0.0, 2.05, 0.0]
    else:
        state[0, st.POS] = 0.0
        state[0, st.QUAT] = st.euler_to_quaternion(np.array([np.radians(95.0), 0.0, 0.0]))
    _, reward, term, trunc, info = env.step(np.zeros(4))
    assert term and not trunc
    assert reward == CRASH_REWARD
    assert info["failure"] == failure and not info["is_success"]


def test_waypoint_time_limit_is_success():
    env = make("quadrl/Waypoint-v0", mode="experiment")
    env.reset(seed=0, options={"vehicle": FIXED, "position": [0.0, 0.0, 0.0], "euler": [0.0, 0.0, 0.0]})
    hover = HOVER_RPM_FIXED / HOVER_RPM_FIXED - 1.0  # action 0
    for k in range(500):
        _, _, term, trunc, info = env.step(np.full(4, hover))
        assert not term
        if trunc:
            break
    assert k == 499 and trunc and info["is_success"] and info["failure"] is None
    assert info["time"] == pytest.approx(12.5)


def test_payload_clips_observed_error_to_one_metre():
    env = make("quadrl/PayloadCourse-v0", disturbances=False)
    obs, info = env.reset(seed=0, options={"position": [0.8, 0.3, 0.5], "euler": [0.0, 0.0, 0.0]})
    true_error = np.array([0.8, 0.3, 0.5]) - PayloadCourseTask.PICKUP
    assert np.linalg.norm(obs[:3]) == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(obs[:3], true_error / np.linalg.norm(true_error), rtol=1e-6)
    near, _ = env.reset(seed=0, options={"position": [-0.6, -0.3, -0.5]})
    np.testing.assert_allclose(near[:3], [0.2, 0.0, 0.0], atol=1e-6)  # under 1 m: unclipped


def test_payload_scripted_flight_phases_and_mass():
    """The pose PID (paper gains) flies the fixed vehicle round the course: the phase advances
    P -> D -> P, the mass goes 1.2 -> 1.56 -> 1.2 with the hub radius, and it succeeds."""
    env = make("quadrl/PayloadCourse-v0", vehicles="fixed", disturbances=False)
    obs, info = env.reset(seed=3)
    controller = PosePID("paper-pose")
    controller.reset(1, env.core.dt)
    seen = {info["phase"]: (info["mass"], env.core.vehicles.r[0], env.core.vehicles.inertia[0].copy())}
    previous_target = None
    for _ in range(1500):
        changed = np.array([previous_target is None or not np.array_equal(previous_target, info["target"])])
        previous_target = info["target"]
        action = controller.act(obs[None], Targets(info["target"][None], np.zeros(1), changed))[0]
        obs, reward, term, trunc, info = env.step(action)
        seen.setdefault(info["phase"], (info["mass"], env.core.vehicles.r[0], env.core.vehicles.inertia[0].copy()))
        if term or trunc:
            break
    assert term and info["is_success"] and info["failure"] is None
    assert list(seen) == ["to_pickup", "to_drop", "to_return", "done"]
    assert seen["to_drop"][0] == pytest.approx(1.3 * 1.2) and seen["to_drop"][1] == pytest.approx(0.2)
    assert seen["to_return"][0] == pytest.approx(1.2) and seen["to_return"][1] == pytest.approx(0.1)
    loaded = seen["to_drop"][2]
    assert loaded[0] == pytest.approx(2 * 1.56 * 0.2**2 / 5 + 2 * 1.56 * 0.3**2)  # inertia follows
    assert info["waypoints_reached"] == 3
    assert info["completion_time"] == pytest.approx(info["time"])
    assert 5.0 < info["completion_time"] < 37.5


def test_payload_timeout():
    env = make("quadrl/PayloadCourse-v0", vehicles="fixed", disturbances=False)
    env.reset(seed=0, options={"position": [-0.5, -0.3, -0.5], "euler": [0.0, 0.0, 0.0]})
    hover = normalized_to_rpm(np.zeros(4))  # the fixed vehicle's hover, 5323 RPM: it stays put
    assert np.allclose(hover, 5323.0)
    for k in range(600):
        _, _, term, trunc, info = env.step(np.zeros(4))
        if term or trunc:
            break
    assert trunc and not term and k == 499
    assert info["failure"] == "timeout" and info["phase"] == "to_pickup" and not info["is_success"]


def test_payload_out_of_bounds():
    env = make("quadrl/PayloadCourse-v0", vehicles="fixed", disturbances=False)
    env.reset(seed=0)
    for _ in range(200):
        _, reward, term, trunc, info = env.step(np.ones(4))
        if term or trunc:
            break
    assert term and info["failure"] == "out_of_bounds" and reward == CRASH_REWARD


def test_sensor_noise_statistics():
    env = make("quadrl/Waypoint-v0", mode="experiment", disturbances=True)
    noise = []
    for seed in range(400):
        obs, _ = env.reset(seed=seed)
        noise.append(obs - env.core.measurement.obs[0])
    noise = np.array(noise)
    # 4800 samples: the standard error of the std estimate is about 0.05 / sqrt(2 * 4800) = 5e-4.
    assert noise.std() == pytest.approx(0.05, abs=3e-3)
    assert abs(noise.mean()) < 4 * 0.05 / np.sqrt(noise.size)
    assert np.all(np.abs(noise.mean(axis=0)) < 5 * 0.05 / np.sqrt(400))  # every component noisy


def test_motor_delay_filter_in_env():
    env = make("quadrl/Waypoint-v0", mode="experiment", disturbances=True)
    env.reset(seed=0, options={"vehicle": FIXED})
    hover = env.core.vehicles.hover_rpm[0]
    commands = [env.core.rpm_from_action(np.ones((1, 4)))[0, 0] for _ in range(6)]
    target = normalized_to_rpm(np.ones(1))[0]
    expected = [target - (target - hover) * 0.5 ** (k + 1) for k in range(6)]
    np.testing.assert_allclose(commands, expected, rtol=1e-12)
    undisturbed = make("quadrl/Waypoint-v0", mode="experiment")
    undisturbed.reset(seed=0)
    assert undisturbed.core.rpm_from_action(np.ones((1, 4)))[0, 0] == target


@pytest.mark.parametrize(
    "options,fragment",
    [
        ({"speed": 1}, "unknown reset option"),
        ({"vehicle": {"mass": 1.0}}, "unknown vehicle parameter"),
        ({"vehicle": {"m": 9.0, "d": 6.0}}, "allowed range"),
        ({"vehicle": {"d": -1.0}}, "propeller diameter"),
        ({"position": [0.0, 0.0]}, "shape"),
        ({"position": [0.0, 3.0, 0.0]}, "flight volume"),
        ({"euler": [2.0, 0.0, 0.0]}, "roll and pitch"),
        ({"position": [np.nan, 0.0, 0.0]}, "not finite"),
        ("fast", "options must be a dict"),
    ],
)
def test_bad_reset_options(options, fragment):
    env = make("quadrl/Waypoint-v0")
    with pytest.raises(ValueError, match=fragment):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize("action,fragment", [(np.zeros(3), "shape"), (np.array([0.0, np.nan, 0.0, 0.0]), "not finite")])
def test_bad_actions(action, fragment):
    env = make("quadrl/PayloadCourse-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=fragment):
        env.step(action)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="mode"):
        gymnasium.make("quadrl/Waypoint-v0", mode="race")
    with pytest.raises(ValueError, match="vehicle set"):
        gymnasium.make("quadrl/Waypoint-v0", vehicles="huge")
    with pytest.raises(ValueError, match="num_envs"):
        gymnasium.make_vec("quadrl/Waypoint-v0", num_envs=0, vectorization_mode="vector_entry_point")


def test_out_of_range_action_is_clipped():
    a = make("quadrl/Waypoint-v0", mode="experiment")
    b = make("quadrl/Waypoint-v0", mode="experiment")
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    for _ in range(5):
        oa, *_ = a.step(np.array([3.0, -7.0, 1.0, -1.0]))
        ob, *_ = b.step(np.array([1.0, -1.0, 1.0, -1.0]))
    np.testing.assert_array_equal(oa, ob)


def test_reset_options_fly_that_exact_vehicle_and_state():
    env = make("quadrl/Waypoint-v0", mode="experiment")
    obs, info = env.reset(seed=1, options={"vehicle": {"d": 8.0, "r": 0.07, "L": 0.25, "m": 0.8}, "position": [0.1, 0.2, 0.3], "euler": [0.05, -0.04, 0.3]})
    assert info["vehicle"] == pytest.approx({"d": 8.0, "r": 0.07, "L": 0.25, "m": 0.8})
    np.testing.assert_allclose(obs[:6], [0.1, 0.2, 0.3, 0.3, 0.05, -0.04], atol=1e-6)
    partial, info = env.reset(seed=1, options={"vehicle": {"d": 7.0}})
    assert info["vehicle"]["d"] == 7.0
    assert 0.1 * 7 - 0.3 <= info["vehicle"]["m"] <= 0.265 * 7 - 0.9  # m drawn within the bounds at d = 7


def test_observation_kernel_agrees_with_the_state_conversions(rng):
    """The environment's fused numba observation kernel restates the Euler and body-velocity
    conversions of quadrl.sim.state for speed; the two must agree."""
    from quadrl.envs.observation import Measurement

    n = 50
    euler = np.column_stack([rng.uniform(-1.4, 1.4, n), rng.uniform(-1.4, 1.4, n), rng.uniform(-3.1, 3.1, n)])
    state = st.make_state(rng.uniform(-3, 3, (n, 3)), euler, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    target, target_yaw = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, n)
    m = Measurement(n)
    m.update(state, target, target_yaw)
    np.testing.assert_allclose(m.obs[:, 0:3], state[:, st.POS] - target, atol=1e-12)
    np.testing.assert_allclose(m.obs[:, 4:6], euler[:, :2], atol=1e-9)
    yaw_error = (euler[:, 2] - target_yaw + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(m.obs[:, 3], yaw_error, atol=1e-9)
    np.testing.assert_allclose(m.obs[:, 6:9], st.body_velocity(state), atol=1e-12)
    np.testing.assert_allclose(m.obs[:, 9:12], state[:, st.RATES], atol=0)
    np.testing.assert_allclose(m.tilt_cos, st.tilt_cosine(state), atol=1e-12)
    np.testing.assert_allclose(m.max_abs_position, np.abs(state[:, st.POS]).max(axis=1), atol=0)
