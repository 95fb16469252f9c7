"""SPEC 10's disturbance effects: each does what its definition says, they compose, they are
deterministic per seed and independent of the batch size, and bad settings get one clear line."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import quadrl  # noqa: F401
from quadrl.envs.effects import EFFECTS, PAPER_DISTURBANCES, effect_table, parse_disturbances
from quadrl.envs.gym_envs import PayloadCourseVectorEnv, WaypointEnv, WaypointVectorEnv
from quadrl.envs.tasks import PayloadCourseTask
from quadrl.sim.motors import rpm_to_normalized
from quadrl.sim.vehicle import GRAVITY, MAX_RPM, Vehicles

HOVER_VEHICLE = {"d": 10.0, "r": 0.1, "L": 0.3, "m": 1.2}  # hovers at action 0 exactly


def _hover_env(disturbances, control_hz=None, **reset):
    env = WaypointEnv(mode="experiment", disturbances=disturbances, control_hz=control_hz)
    obs, info = env.reset(seed=0, options={"vehicle": HOVER_VEHICLE, "position": [0, 0, 0], "euler": [0, 0, 0], **reset})
    return env, obs


def test_true_is_the_papers_pair_bit_for_bit():
    a = WaypointVectorEnv(4, mode="experiment", disturbances=True)
    b = WaypointVectorEnv(4, mode="experiment", disturbances=dict(PAPER_DISTURBANCES))
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(80):
        act = rng.uniform(-0.2, 0.2, (4, 4))
        oa = a.step(act)[0]
        ob = b.step(act)[0]
    np.testing.assert_array_equal(oa, ob)
    np.testing.assert_array_equal(a.core.sim.state, b.core.sim.state)


def test_constant_wind_pushes_a_hovering_vehicle_as_the_closed_form():
    w = 0.05
    env, _ = _hover_env({"wind": {"mean": [w, 0.0, 0.0]}})
    steps = 40
    for _ in range(steps):
        env.step(np.zeros(4))
    t = steps * env.core.dt
    assert env.core.sim.state[0, 0] == pytest.approx(w * GRAVITY * t**2 / 2, rel=1e-9)


def test_steady_wind_strength_has_a_drawn_horizontal_direction():
    env = WaypointVectorEnv(64, mode="experiment", disturbances={"wind": 0.1})
    env.reset(seed=0)
    env.step(np.zeros((64, 4)))
    force = env.core.sim.force
    weight = env.core.vehicles.m * GRAVITY
    np.testing.assert_allclose(np.linalg.norm(force[:, :2], axis=1), 0.1 * weight, rtol=1e-12)
    assert np.all(force[:, 2] == 0.0)
    angles = np.arctan2(force[:, 1], force[:, 0])
    assert np.ptp(angles) > 5.0  # directions spread round the circle


def test_gust_is_ornstein_uhlenbeck_with_the_stationary_std_and_correlation_time():
    sigma, tau = 0.1, 0.5
    env = WaypointVectorEnv(400, mode="experiment", disturbances={"wind": {"gust": sigma, "tau": tau}})
    # Hovering vehicles at the centre: none leaves the box (an autoreset would redraw its gust).
    env.reset(seed=1, options={"vehicle": HOVER_VEHICLE, "position": [0, 0, 0], "euler": [0, 0, 0]})
    samples = []
    for _ in range(60):
        env.step(np.zeros((400, 4)))
        samples.append(env.core.effects["wind"].gust_state.copy() * sigma)
    kept = env.core.steps == 60  # the few that drifted out of the box were reset: leave them out
    assert kept.mean() > 0.8
    g = np.stack(samples)[:, kept]  # (T, N, 3)
    assert g.std() == pytest.approx(sigma, rel=0.05)
    lag = int(round(tau / env.core.dt))  # one correlation time: correlation e^-1
    corr = np.mean(g[:-lag] * g[lag:]) / np.mean(g * g)
    assert corr == pytest.approx(np.exp(-1.0), abs=0.05)


def test_latency_holds_hover_then_applies_the_delayed_command():
    k = 3
    env, _ = _hover_env({"latency": k})
    core = env.core
    hover = core.vehicles.hover_rpm[0]
    commands = [core.rpm_from_action(np.full((1, 4), 0.1 * (i + 1))) for i in range(6)]
    for i, rpm in enumerate(commands):
        expected = hover if i < k else 5323.0 * (1 + 0.1 * (i + 1 - k))
        np.testing.assert_allclose(rpm, expected)


def test_motor_delay_keeps_its_time_constant_at_another_rate():
    """beta 0.5 at 40 Hz; at 100 Hz beta ** 0.4: after 0.1 s the filters agree."""
    out = {}
    for hz in (40, 100):
        env, _ = _hover_env({"motor_delay": 0.5}, control_hz=hz)
        core = env.core
        hover = core.vehicles.hover_rpm[0]
        step = np.full((1, 4), 0.5)
        for _ in range(int(round(0.1 * hz))):
            rpm = core.rpm_from_action(step)
        out[hz] = (rpm[0, 0] - hover) / (5323.0 * 1.5 - hover)
    assert out[40] == pytest.approx(1 - 0.5**4, rel=1e-12)
    assert out[100] == pytest.approx(out[40], rel=1e-9)


def test_rpm_cap_clips_the_commands():
    env, _ = _hover_env({"rpm_max": 7000.0})
    env.step(np.ones(4))
    assert np.all(env.core.sim.motor_cap == 7000.0)
    # The vehicle accelerates up as it would with 7000 RPM on every motor, not 10646.
    free, _ = _hover_env(False)
    free.step(np.full(4, rpm_to_normalized(7000.0)))
    np.testing.assert_allclose(env.core.sim.state, free.core.sim.state, rtol=1e-12, atol=1e-15)


def test_motor_fault_weakens_one_motor_from_its_onset():
    env, _ = _hover_env({"motor_fault": {"efficiency": 0.5, "motor": 2, "onset": 0.1}})
    dt = env.core.dt
    for _ in range(int(round(0.1 / dt))):
        env.step(np.zeros(4))
        assert np.all(env.core.sim.efficiency == 1.0)
    env.step(np.zeros(4))
    np.testing.assert_array_equal(env.core.sim.efficiency[0], [1.0, 0.5, 1.0, 1.0])


def test_motor_fault_draws_its_motor_per_episode():
    env = WaypointVectorEnv(200, mode="experiment", disturbances={"motor_fault": 0.7})
    env.reset(seed=0)
    env.step(np.zeros((200, 4)))
    eff = env.core.sim.efficiency
    assert np.all(np.sort(eff, axis=1) == [0.7, 1.0, 1.0, 1.0])
    counts = np.bincount(np.argmin(eff, axis=1), minlength=4)
    assert counts.min() > 25  # all four motors drawn


def test_inertia_scale_and_payload_set_the_vehicle():
    env, _ = _hover_env({"inertia_scale": 0.25})
    free, _ = _hover_env(False)
    np.testing.assert_allclose(env.core.vehicles.inertia, 0.25 * free.core.vehicles.inertia, rtol=1e-15)
    course = PayloadCourseVectorEnv(3, disturbances={"payload": [0.0, 0.3, 1.0]})
    course.reset(seed=0)
    np.testing.assert_allclose(course.core.task.payload_factor, [1.0, 1.3, 2.0])
    with pytest.raises(ValueError, match="payload course only"):
        WaypointEnv(mode="experiment", disturbances={"payload": 0.5}).reset(seed=0)


def test_noise_sigma_per_vehicle():
    env = WaypointVectorEnv(3, mode="experiment", disturbances={"noise": [0.0, 0.1, 0.5]})
    env.reset(seed=0, options={"vehicle": HOVER_VEHICLE, "position": [0, 0, 0], "euler": [0, 0, 0]})
    samples = np.stack([env.step(np.zeros((3, 4)))[0] for _ in range(200)])
    truth = env.core.measurement.obs
    std = samples[:, :, 6:].std(axis=(0, 2))  # velocities and rates stay ~0 at hover
    assert std[0] < 1e-3 and std[1] == pytest.approx(0.1, rel=0.1) and std[2] == pytest.approx(0.5, rel=0.1)
    assert truth.shape == (3, 12)


def test_one_batch_flies_a_ladder_and_matches_single_envs():
    """Per-vehicle severities through reset options: vehicle i of the vector env flies exactly
    what a single env flies with severity i and seed s + i."""
    spec = {"noise": 0.05, "motor_delay": 0.5, "latency": 1, "wind": {"strength": 0.05, "gust": 0.05},
            "motor_fault": 0.8, "rpm_max": 9000.0, "inertia_scale": 0.5}
    ladder = {"latency": [0, 1, 2, 3], "wind": {"strength": [0.0, 0.05, 0.1, 0.2], "gust": 0.05}}
    vec = PayloadCourseVectorEnv(4, disturbances=spec)
    obs, _ = vec.reset(seed=10, options={"disturbances": ladder})
    rng = np.random.default_rng(5)
    actions = rng.uniform(-0.1, 0.1, (50, 4, 4))
    vec_obs, ended = [obs], np.full(4, len(actions))
    for t, a in enumerate(actions):
        o, _, term, trunc, _ = vec.step(a)
        vec_obs.append(o)
        ended[(term | trunc) & (ended == len(actions))] = t + 1
    for i in range(4):
        single = quadrl.envs.PayloadCourseEnv(disturbances=spec)
        o, _ = single.reset(seed=10 + i, options={"disturbances": {"latency": ladder["latency"][i],
                                                                    "wind": {"strength": ladder["wind"]["strength"][i], "gust": 0.05}}})
        seq = [o]
        for a in actions:
            seq.append(single.step(a[i])[0])
        k = ended[i] + 1  # up to the episode's last observation (the vector env autoresets after)
        np.testing.assert_array_equal(np.stack(seq)[:k], np.stack(vec_obs)[:k, i])
    assert ended.max() > 10


def test_effects_are_deterministic_per_seed():
    spec = {"noise": 0.1, "wind": {"gust": 0.1}, "motor_fault": 0.6, "latency": 2}
    runs = []
    for _ in range(2):
        env = PayloadCourseVectorEnv(5, disturbances=spec)
        env.reset(seed=7)
        for _ in range(30):
            env.step(np.zeros((5, 4)))
        runs.append(env.core.sim.state.copy())
    np.testing.assert_array_equal(*runs)


def test_severities_persist_through_autoreset():
    env = WaypointVectorEnv(2, mode="experiment", disturbances={"latency": 0})
    env.reset(seed=0, options={"disturbances": {"latency": [0, 4]}})
    env.core.steps[:] = 10_000  # end both episodes at the next step
    env.step(np.zeros((2, 4)))
    env.step(np.zeros((2, 4)))  # autoreset
    np.testing.assert_array_equal(env.core.effects["latency"].values["steps"], [0, 4])


def test_gymnasium_make_takes_a_mapping():
    env = gymnasium.make("quadrl/PayloadCourse-v0", disturbances={"noise": 0.1, "latency": 2}, control_hz=100)
    env.reset(seed=0)
    assert env.unwrapped.core.dt == pytest.approx(0.01)
    assert env.unwrapped.core.task.steps_per_leg == 1250  # 12.5 s at 100 Hz
    assert set(env.unwrapped.core.effects) == {"noise", "latency"}


@pytest.mark.parametrize("spec, needle", [
    ({"nosie": 0.1}, "unknown effect 'nosie'"),
    ({"noise": -0.1}, r"noise'\] = -0.1 is outside the allowed range"),
    ({"noise": float("nan")}, "noise"),
    ({"noise": float("inf")}, "noise"),
    ({"noise": "abc"}, "must be a number"),
    ({"latency": 1.5}, "whole number"),
    ({"latency": -1}, "latency"),
    ({"motor_delay": 1.0}, r"\[0, 1\)"),
    ({"motor_fault": 0.0}, r"\(0, 1\]"),
    ({"motor_fault": 1.2}, r"\(0, 1\]"),
    ({"motor_fault": {"efficiency": 0.5, "motor": 5}}, "motor index in 1-4"),
    ({"motor_fault": {"efficiency": 0.5, "motor": 0}}, "motor index in 1-4"),
    ({"motor_fault": {"motor": 2}}, "needs an 'efficiency'"),
    ({"wind": {"mean": [0.1, 0.0]}}, "shape"),
    ({"wind": {"speed": 1}}, "unknown field"),
    ({"wind": {"tau": 0}}, "tau"),
    ({"rpm_max": 0}, "rpm_max"),
    ({"inertia_scale": -1}, "inertia_scale"),
    ("yes", "must be True, False or a mapping"),
])
def test_bad_settings_get_one_clear_line(spec, needle):
    with pytest.raises(ValueError, match=needle) as info:
        WaypointEnv(mode="experiment", disturbances=spec)
    assert "\n" not in str(info.value)


def test_bad_reset_severities_are_refused():
    env = WaypointVectorEnv(3, mode="experiment", disturbances=False)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.reset(seed=0, options={"disturbances": {"noise": [0.1, 0.2]}})
    with pytest.raises(ValueError, match="mapping"):
        env.reset(seed=0, options={"disturbances": 0.1})


def test_every_effect_is_documented_and_parses_its_neutral_value():
    table = effect_table()
    assert [row["effect"].strip("`") for row in table] == list(EFFECTS)
    for key, cls in EFFECTS.items():
        assert cls.__doc__ and cls.unit and cls.summary
        assert parse_disturbances({key: cls.neutral}, 2)[key]


def test_non_finite_state_is_a_failure_never_a_success():
    env = gymnasium.make("quadrl/Waypoint-v0", mode="experiment")
    env.reset(seed=0, options={"vehicle": {"r": 1e-100, "L": 1e-100}, "allow_outside_envelope": True})
    for _ in range(500):
        obs, reward, terminated, truncated, info = env.step([0.1, -0.1, 0.1, -0.1])
        if terminated or truncated:
            break
    assert terminated and not info["is_success"]
    assert info["failure"] == "non_finite"
    assert np.all(np.isfinite(obs))


def test_vehicles_outside_the_envelope_are_refused_unless_allowed():
    env = gymnasium.make("quadrl/Waypoint-v0", mode="experiment")
    for vehicle, needle in (({"d": 1e6}, "propeller diameter"), ({"m": 1e-12}, "mass"), ({"L": 1e6}, "arm length"),
                            ({"r": 1e-300, "L": 1e-300}, "hub radius"), ({"d": "abc"}, "must be a finite number")):
        with pytest.raises(ValueError, match=needle):
            env.reset(seed=0, options={"vehicle": vehicle})
    with pytest.raises(ValueError, match="allow_outside_envelope"):
        env.reset(seed=0, options={"allow_outside_envelope": "yes"})


def test_bad_actions_get_one_clear_line():
    env = gymnasium.make("quadrl/Waypoint-v0", mode="experiment")
    env.reset(seed=0)
    for action in ("abcd", [[0.1, 0.2], [0.3]], [0.1, 0.2, 0.3], [np.nan, 0, 0, 0]):
        with pytest.raises(ValueError) as info:
            env.step(action)
        assert "\n" not in str(info.value)
    vec = WaypointVectorEnv(2, mode="experiment")
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        vec.step("abcd")


def test_steps_per_leg_must_be_whole():
    with pytest.raises(ValueError, match="whole number"):
        gymnasium.make("quadrl/PayloadCourse-v0", steps_per_leg=2.5)


def test_overloaded_payload_is_flown_and_reported_infeasible():
    env = PayloadCourseVectorEnv(2, disturbances={"payload": [0.3, 20.0]})
    env.reset(seed=0, options={"vehicle": {"d": 10.0, "m": 1.0}})
    assert env.core.feasible().tolist() == [True, False]


def test_a_weak_motor_is_infeasible_where_four_of_it_cannot_hover():
    """A hover balances every torque, so all four motors give the weak one's thrust: the loaded
    vehicle is feasible only with ``4 f`` motors' lift, not ``3 + f`` (the bound itself is checked
    against the rotor model below): 2% short of the loaded weight it is infeasible, 2% over feasible,
    though ``3 + f`` clears the weight in both."""
    v = Vehicles(np.array([10.0]), np.array([0.1]), np.array([0.2]), np.array([1.0]))
    loaded_weight = v.m[0] * PayloadCourseTask.PAYLOAD_MASS_FACTOR * GRAVITY
    per_motor = v.thrust_coeff[0] * MAX_RPM**2
    # efficiencies where 4 f falls short of the loaded weight while 3 + f clears it, and one above both
    short = 0.98 * loaded_weight / (4 * per_motor)
    ample = 1.02 * loaded_weight / (4 * per_motor)
    assert (3 + short) * per_motor > loaded_weight and short < ample <= 1.0
    env = PayloadCourseVectorEnv(2, disturbances={"motor_fault": {"efficiency": [short, ample], "motor": 2}})
    env.reset(seed=0, options={"vehicle": {"d": 10.0, "r": 0.1, "L": 0.2, "m": 1.0}})
    assert env.core.feasible().tolist() == [False, True]


@pytest.mark.parametrize("weak", [0, 1, 2, 3])
@pytest.mark.parametrize("efficiency", [0.3, 0.55, 0.9])
def test_hover_motors_is_the_most_lift_with_every_torque_balanced(weak, efficiency):
    """``hover_motors`` against the simulator's own rotor model: the largest collective thrust over
    every choice of motor speeds up to the cap with zero roll, pitch and yaw torque (a linear
    programme in the squared speeds) is ``4 f`` motors' worth, whichever motor is the weak one."""
    from scipy.optimize import linprog

    from quadrl.sim.dynamics import rotor_wrench
    from quadrl.sim.vehicle import hover_motors

    k_T, arm = 2e-8, 0.2
    e = np.ones(4)
    e[weak] = efficiency
    # columns: the wrench (F, tau_x, tau_y, tau_z) of one motor at the cap, over one full motor's
    # thrust there; the model is linear in the squared speed, the programme's variable (0 to 1)
    full = k_T * MAX_RPM**2
    wrench = np.array([rotor_wrench(k_T, arm, *(MAX_RPM * np.eye(4)[i]), *e) for i in range(4)]).T / full
    best = linprog(-wrench[0], A_eq=wrench[1:], b_eq=np.zeros(3), bounds=[(0.0, 1.0)] * 4)
    assert best.status == 0
    np.testing.assert_allclose(-best.fun, hover_motors(efficiency), rtol=1e-7)
    assert hover_motors(efficiency) < 3.0 + efficiency  # the rule it replaces claimed more
