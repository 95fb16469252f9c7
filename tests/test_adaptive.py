"""The adaptive controller (issue 13): its history window, its training course and distribution,
its learner with privileged critics, and the controller that flies it."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from quadrl.controllers.base import Targets
from quadrl.envs.core import CoreConfig
from quadrl.envs.gym_envs import QuadrotorVectorEnv
from quadrl.envs.observation import BODY_RATES, EULER_ERROR
from quadrl.envs.tasks import steady_at_target
from quadrl.envs.training_course import TrainingCourseTask
from quadrl.policy.history import HistoryWindow, input_width
from quadrl.policy.inputs import ActorInputs
from quadrl.policy.integral import PositionIntegral
from quadrl.rl.adaptive import (
    PRIVILEGED_WIDTH,
    AdaptiveConfig,
    AdaptiveTrainingEnv,
    Range,
    RandomizedVectorEnv,
    discounts,
    weak_motors,
)
from quadrl.rl.sac import SACConfig
from quadrl.rl.train import TrainConfig, train
from quadrl.sim.vehicle import GRAVITY

TINY = SACConfig(preset="test", episodes=6, num_envs=4, hidden=(32, 32), buffer_size=20_000, initial_random_steps=200,
                 batch_size=64, gradient_steps_per_episode=8, actor_lr=3e-4)
SHORT = AdaptiveConfig(history=3, leg_s=1.0)


# ----------------------------------------------------------------------------- the window
def test_window_layout_newest_first():
    w = HistoryWindow(2, 3, 1 / 100)
    first = np.arange(24, dtype=np.float32).reshape(2, 12)
    w.reset([0, 1], first)
    rows = w.inputs(first)
    assert rows.shape == (2, input_width(3)) == (2, 12 + 3 * 16 + 1)
    np.testing.assert_array_equal(rows[:, 12:24], first)  # the start: the first observation K times
    np.testing.assert_array_equal(rows[:, 12 + 36 : 12 + 48], 0.0)  # and the hover action
    assert rows[0, -1] == pytest.approx(0.4)  # 100 Hz: 10 ms / 25 ms
    second = first + 100
    w.push(first, np.full((2, 4), 0.5))
    w.push(second, np.full((2, 4), -2.0))  # stored clipped, as the motors take it
    rows = w.inputs(second + 100)
    np.testing.assert_array_equal(rows[:, 12:24], second)  # o_(t-1)
    np.testing.assert_array_equal(rows[:, 24:36], first)  # o_(t-2)
    np.testing.assert_array_equal(rows[:, 48:52], -1.0)  # a_(t-1)
    np.testing.assert_array_equal(rows[:, 52:56], 0.5)  # a_(t-2)
    w.reset([1], second[1:])
    assert (w.inputs(second)[1, 48:60] == 0.0).all() and (w.inputs(second)[0, 48:52] == -1.0).all()


def test_actor_inputs_shift_then_fill_then_push():
    """What the controller and the test flights feed the actor: the observation shifted by its
    integral, the window filled with that shifted observation on the first step, and the window's
    next entry the shifted observation and the action taken on it."""
    rng = np.random.default_rng(3)
    obs = [rng.uniform(-0.1, 0.1, (3, 12)) for _ in range(3)]
    inputs = ActorInputs(3, 1 / 40, history=2, integral=True)
    integral, window = PositionIntegral(3, 1 / 40), HistoryWindow(3, 2, 1 / 40)
    for t, o in enumerate(obs):
        seen = integral.shift(o)
        if t == 0:
            window.reset(np.arange(3), seen)
        np.testing.assert_array_equal(inputs.rows(o), window.inputs(seen))
        action = np.full((3, 4), 0.3 * t - 0.4)
        inputs.acted(action)
        window.push(seen, action)
    assert not np.array_equal(seen[:, 0:3], np.float32(obs[-1][:, 0:3]))  # the integral did shift e
    plain = ActorInputs(3, 1 / 40, history=None, integral=False)
    assert plain.rows(obs[0]) is obs[0]  # the paper's policy reads the observation as it is
    plain.acted(np.zeros((3, 4)))


@pytest.mark.parametrize("bad", [-1, 65, 2.5, True, "8", None])
def test_bad_history_lengths_get_one_line(bad):
    with pytest.raises(ValueError, match=r"history = .* must be a whole number of control steps in \[0, 64\]"):
        AdaptiveConfig(history=bad)


@pytest.mark.parametrize("ranges, message", [
    ({"noise": Range(0.2, 0.1)}, r"ranges\['noise'\] = \[0.2, 0.1\] must lie in \[0, 0.5\].*lo <= hi"),
    ({"motor_delay": Range(0.0, 1.0)}, r"ranges\['motor_delay'\] = \[0, 1\] must lie in \[0, 0.99\]"),
    ({"wind": Range(0.0, 0.1, p=1.5)}, r"ranges\['wind'\].p = 1.5 must be a probability in \[0, 1\]"),
    ({"inertia_scale_paper": Range(0.0, 1.0, log=True)}, r"lie in \[0.01, 10\]"),
    ({"gravity": Range(0.0, 1.0)}, r"unknown range\(s\) \['gravity'\]; allowed: noise, "),
    ({"noise": Range(0.0, float("nan"))}, r"ranges\['noise'\] = .* must hold finite numbers"),
    ({"noise": (0.0, 0.1)}, r"ranges\['noise'\] = \(0.0, 0.1\) must be a Range\(lo, hi, p, log\)"),
])
def test_bad_ranges_get_one_line(ranges, message):
    with pytest.raises(ValueError, match=message):
        AdaptiveConfig(ranges=ranges)


@pytest.mark.parametrize("field, value", [("agile_share", 1.5), ("leg_s", 0.0), ("max_load", -0.1), ("paper_hz", 0.0),
                                          ("min_thrust_to_weight", float("inf")), ("jump_m", 2.5), ("first_target_m", -0.1), ("start_m", 0.0),
                                          ("arrival_bonus", -1.0), ("rate_penalty", 10.5)])
def test_bad_course_settings_get_one_line(field, value):
    with pytest.raises(ValueError, match=rf"adaptive config: {field} = .* must be a number in"):
        AdaptiveConfig(**{field: value})


def test_config_round_trips_through_its_dict():
    config = AdaptiveConfig(history=5, ranges={"noise": Range(0.0, 0.2, p=0.5)})
    assert AdaptiveConfig.from_dict(config.to_dict()) == config
    assert config.ranges["wind"] == AdaptiveConfig().ranges["wind"]  # the rest keep their defaults


def test_agile_ranges_override_the_agile_familys_draws_alone():
    """Round 17: the paper's vehicles draw latencies to 125 ms (5 steps at 40 Hz), the agile ones keep
    the default 75 ms (7 steps at 100 Hz, inside their 8-step window), and the config records both."""
    config = AdaptiveConfig(ranges={"latency_s": Range(0.1, 0.125)}, agile_ranges={"latency_s": Range(0.0, 0.03)})
    assert config.family_ranges("paper")["latency_s"] == Range(0.1, 0.125)
    assert config.family_ranges("agile")["latency_s"] == Range(0.0, 0.03)
    assert config.family_ranges("agile")["noise"] == config.ranges["noise"]  # the rest as the paper's
    assert AdaptiveConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    assert AdaptiveConfig().agile_ranges == {} and AdaptiveConfig.from_dict({}).agile_ranges == {}
    both = AdaptiveTrainingEnv(64, config)
    both.set_progress(1.0)
    both.reset(seed=0)
    paper, agile = (env.core.severities()["latency"] for env, _ in both.parts)
    assert set(np.unique(paper)) <= {4, 5} and 4 in paper and 5 in paper  # 0.1-0.125 s at 40 Hz
    assert set(np.unique(agile)) <= {0, 1, 2, 3} and agile.max() >= 2  # 0-30 ms at 100 Hz


@pytest.mark.parametrize("agile_ranges, message", [
    ({"latency_s": Range(0.0, 0.5)}, r"agile_ranges\['latency_s'\] = \[0, 0.5\] must lie in \[0, 0.25\]"),
    ({"gravity": Range(0.0, 1.0)}, r"agile_ranges: unknown range\(s\) \['gravity'\]"),
    ({"inertia_scale_paper": Range(0.5, 1.0)}, r"agile_ranges\['inertia_scale_paper'\] is the paper family's"),
    ([1], r"agile_ranges = \[1\] must map effect names"),
    ({"noise": {"hi": 0.1}}, r"agile_ranges\['noise'\] = \{'hi': 0.1\} must give lo and hi"),  # a dict form, given directly
])
def test_bad_agile_ranges_get_one_line(agile_ranges, message):
    with pytest.raises(ValueError, match=message):
        AdaptiveConfig(agile_ranges=agile_ranges)


def test_bad_encoder_sizes_get_one_line():
    with pytest.raises(ValueError, match=r"hidden = \(\) must be a non-empty list of positive sizes"):
        SACConfig(hidden=())
    with pytest.raises(ValueError, match=r"hidden = \(256, 0\)"):
        SACConfig(hidden=(256, 0))


# ----------------------------------------------------------------------------- the course
def _course(n=64, max_load=1.0):
    task = TrainingCourseTask(10, max_load=max_load, pickup_probability=1.0, drop_probability=1.0)
    env = QuadrotorVectorEnv(task, CoreConfig(40.0, "training"), n)
    env.reset(seed=3)
    return env, task


def test_course_moves_the_target_and_loads_then_drops_in_flight():
    env, task = _course()
    core = env.core
    empty = core.vehicles.m.copy()
    hover = np.zeros((core.n, 4))
    for step in range(1, 31):
        env.step(hover)
        if step < 10:
            assert np.all(core.target_position == 0.0)
        if step == 10:
            flying = core.steps == 10
            np.testing.assert_allclose(core.target_position[flying], task.targets[flying, 1])
            np.testing.assert_allclose(core.vehicles.m[flying], empty[flying] * task.load_factor[flying])
            assert np.all(np.linalg.norm(task.targets[:, 1], axis=1) <= 1.0 + 1e-12)
            jumps = np.linalg.norm(np.diff(task.targets, axis=1), axis=2)
            assert jumps.max() <= 1.0 + 1e-12 and jumps.mean() > 0.4  # at most the waypoint task's start distance
            assert 1.0 <= task.load_factor.min() and task.load_factor.max() <= 2.0 and task.load_factor.std() > 0.1
        if step == 20:
            flying = core.steps == 20
            np.testing.assert_allclose(core.vehicles.m[flying], empty[flying])  # dropped again
            np.testing.assert_allclose(core.target_position[flying], task.targets[flying, 2])


def test_longer_legs_draw_the_first_target_and_jump_further_and_leave_the_default_stream():
    """``first_target_radius`` draws the first target (the start 1 m around it) from three more
    uniforms; ``jump_radius`` bounds the jumps. With neither, the schedule is the one before."""
    n = 512
    default = _course(n)[1]
    plain, long = (TrainingCourseTask(10, pickup_probability=1.0, drop_probability=1.0, **kw) for kw in
                   ({"jump_radius": 1.0, "first_target_radius": 0.0}, {"jump_radius": 2.0, "first_target_radius": 1.0}))
    envs = []
    for task in (plain, long):
        envs.append(QuadrotorVectorEnv(task, CoreConfig(40.0, "training"), n))
        envs[-1].reset(seed=3)
    np.testing.assert_array_equal(plain.targets, default.targets)
    assert np.all(plain.targets[:, 0] == 0.0) and plain.spawn_draws == long.spawn_draws - 3
    first = long.targets[:, 0]
    assert np.all(np.linalg.norm(first, axis=1) <= 1.0 + 1e-12) and np.linalg.norm(first, axis=1).mean() > 0.6
    np.testing.assert_array_equal(envs[1].core.target_position, first)
    error = envs[1].core.measurement.error_norm
    assert error.max() <= 1.0 + 1e-9 and error.mean() > 0.5  # the start lies in the 1 m ball around the first target
    jumps = np.linalg.norm(np.diff(long.targets, axis=1), axis=2)
    assert 1.0 < jumps.max() <= 2.0 + 1e-12 and (jumps > 1.5).mean() > 0.03
    assert np.linalg.norm(long.targets, axis=2).max() <= 1.0 + 1e-12
    with pytest.raises(ValueError, match=r"first_target_radius = 1.5 must be a number in \[0, 1\]"):
        TrainingCourseTask(10, first_target_radius=1.5)


def test_a_closer_start_starts_closer_and_leaves_the_rest_of_the_stream():
    """``start_radius`` scales the start's draw around the first target; the targets, loads and
    attitudes are the same draws as with the default 1 m."""
    n = 512
    near, far = (TrainingCourseTask(10, pickup_probability=1.0, drop_probability=1.0, start_radius=r) for r in (0.3, 1.0))
    envs = []
    for task in (near, far):
        envs.append(QuadrotorVectorEnv(task, CoreConfig(40.0, "training"), n))
        envs[-1].reset(seed=3)
    np.testing.assert_array_equal(near.targets, far.targets)
    np.testing.assert_array_equal(near.load_factor, far.load_factor)
    np.testing.assert_allclose(envs[0].core.measurement.error_norm, 0.3 * envs[1].core.measurement.error_norm, rtol=1e-6, atol=1e-9)
    assert envs[0].core.measurement.error_norm.max() <= 0.3 + 1e-9
    with pytest.raises(ValueError, match=r"start_radius = 0 must be a number in \[0.05, 1\]"):
        TrainingCourseTask(10, start_radius=0)


def test_course_schedule_follows_the_seed():
    a, ta = _course(8)
    b, tb = _course(8)
    np.testing.assert_array_equal(ta.targets, tb.targets)
    np.testing.assert_array_equal(ta.load_factor, tb.load_factor)


@pytest.mark.parametrize("balanced, hover", [(False, False), (True, False), (False, True)])
def test_randomized_env_draws_conditions_per_episode_within_ranges(balanced, hover):
    """The effects within their ranges, and every loaded vehicle able to climb at its cap by the
    feasibility check's count of motors (``AdaptiveConfig.balanced_lift``, ``hover_lift``)."""
    config = AdaptiveConfig(balanced_lift=balanced, hover_lift=hover)
    env = RandomizedVectorEnv(256, "paper", 40.0, config)
    env.seed_randomizer(0)
    env.reset(seed=0)
    sev = env.core.severities()
    assert 0.0 <= sev["noise"].min() and sev["noise"].max() <= 0.15 and sev["noise"].std() > 0.02
    assert 0.0 <= sev["motor_delay"].min() and sev["motor_delay"].max() <= 0.85
    latency = sev["latency"]
    assert set(np.unique(latency)) <= {0, 1, 2, 3} and 0.3 < np.mean(latency == 0) < 0.8
    k = sev["inertia_scale"]
    assert 0.3 < np.mean(k == 1.0) < 0.7 and k.min() >= 0.05 and k.max() <= 1.5
    # Every loaded vehicle can climb at its cap: thrust-to-weight >= the configured minimum, or,
    # for the few of the paper's set that are weaker than that when empty, all they have.
    v = env.core.vehicles
    cap = env.core.effects["rpm_max"].values["rpm"]
    fault = env.core.effects["motor_fault"].values["efficiency"]
    weight = env.core.task.loaded_mass(env.core) * GRAVITY
    # every torque balanced (all four at the weak one's thrust), roll and pitch only, or the others at full
    motors = 4.0 * fault if hover else 2.0 + 2.0 * fault if balanced else 3.0 + fault
    ratio = motors * v.thrust_coeff * cap**2 / weight
    empty_at_full_speed = motors * v.thrust_coeff * 10646.0**2 / (v.m * GRAVITY)
    assert np.all(ratio >= np.minimum(config.min_thrust_to_weight, empty_at_full_speed) * (1 - 1e-9))
    assert np.mean(cap < 10646.0) > 0.1 and np.mean(env.core.task.load_factor > 1.0) > 0.5


def test_balanced_lift_lightens_loads_and_raises_caps_only_for_weak_motors():
    """The same draws under both counts: with the torques balanced a vehicle with a weak motor gets
    a load no heavier and a cap no lower, some strictly; a vehicle without a fault is unchanged."""
    cores = []
    for balanced in (False, True):
        env = RandomizedVectorEnv(512, "paper", 40.0, AdaptiveConfig(balanced_lift=balanced))
        env.seed_randomizer(0)
        env.reset(seed=0)
        cores.append(env.core)
    fault = cores[0].effects["motor_fault"].values["efficiency"]
    np.testing.assert_array_equal(fault, cores[1].effects["motor_fault"].values["efficiency"])
    load = [c.task.load_factor for c in cores]
    cap = [c.effects["rpm_max"].values["rpm"] for c in cores]
    assert np.all(load[1] <= load[0]) and np.all(cap[1] >= cap[0])
    healthy = fault >= 1.0
    np.testing.assert_array_equal(load[1][healthy], load[0][healthy])
    np.testing.assert_array_equal(cap[1][healthy], cap[0][healthy])
    assert np.any(load[1] < load[0]) or np.any(cap[1] > cap[0])


def test_hover_lift_makes_every_fault_episode_one_that_hovers():
    """With ``hover_lift`` every loaded vehicle with a weak motor hovers at its cap with the margin,
    all four motors at the weak one's thrust (``4 f``): the load is lightened and the cap raised first,
    the weak motor strengthened only where the empty vehicle at the full cap still falls short, and
    weak motors stay in the draw. Under ``balanced_lift`` (``2 + 2 f``) the same draws leave many
    that cannot hover at all (docs/adaptive.md, round 19)."""
    envs = {}
    for rule in ("balanced_lift", "hover_lift"):
        env = RandomizedVectorEnv(2048, "paper", 40.0, AdaptiveConfig(**{rule: True}))
        env.seed_randomizer(0)
        env.reset(seed=0)
        envs[rule] = env.core
    margins = {}
    for rule, core in envs.items():
        fault = core.effects["motor_fault"].values["efficiency"]
        cap = core.effects["rpm_max"].values["rpm"]
        lift = 4.0 * fault * core.vehicles.thrust_coeff * cap**2
        margins[rule] = (fault, lift / (core.task.loaded_mass(core) * GRAVITY))
    fault, margin = margins["hover_lift"]
    weak = fault < 1.0
    assert weak.mean() > 0.2 and np.percentile(fault[weak], 10) < 0.5
    assert np.all(margin[weak] >= 1.3 * (1 - 1e-9))  # AdaptiveConfig's default min_thrust_to_weight
    drawn = envs["balanced_lift"].effects["motor_fault"].values["efficiency"]
    assert np.all(fault >= drawn) and np.any(fault > drawn) and np.array_equal(fault[drawn >= 1.0], drawn[drawn >= 1.0])
    old_fault, old_margin = margins["balanced_lift"]
    assert np.mean(old_margin[old_fault < 1.0] < 1.0) > 0.2
    assert envs["hover_lift"].feasible().all() and not envs["balanced_lift"].feasible().all()  # the suite's own check agrees
    with pytest.raises(ValueError, match="balanced_lift and hover_lift are two rules for the same lift check; set one"):
        AdaptiveConfig(balanced_lift=True, hover_lift=True)
    with pytest.raises(ValueError, match="hover_lift = 'no' must be true or false"):
        AdaptiveConfig.from_dict({"hover_lift": "no"})


def test_the_fault_episode_benchmark_counts_the_episodes_that_cannot_hover(benchmark_script):
    """``benchmarks/fault_episode_margins.py``: under ``balanced_lift`` part of the weak-motor
    episodes cannot hover, more of them the weaker the motor; under ``hover_lift`` none."""
    margins = benchmark_script("fault_episode_margins").hover_margins
    for config, expect_some in ((AdaptiveConfig(balanced_lift=True), True), (AdaptiveConfig(hover_lift=True), False)):
        efficiency, margin = margins(config, "paper", 512, 3)
        weak = efficiency < 1.0
        assert 0.2 < weak.mean() < 0.8 and np.all(margin > 0)
        short = margin[weak] < 1.0
        assert short.any() == expect_some
        if expect_some:
            assert np.mean(short[efficiency[weak] < 0.5]) > np.mean(short[efficiency[weak] >= 0.7])


def test_training_env_rows_privileged_and_discounts():
    env = AdaptiveTrainingEnv(6, SHORT)
    rows, _ = env.reset(seed=2)
    assert rows.shape == (6, SHORT.input_width) and env.privileged.shape == (6, PRIVILEGED_WIDTH)
    np.testing.assert_allclose(env.periods, [1 / 40] * 3 + [1 / 100] * 3)
    np.testing.assert_allclose(discounts(0.99, env.periods), [0.99**0.5] * 3 + [0.99**0.2] * 3, rtol=1e-6)
    np.testing.assert_allclose(rows[:, -1], [1.0] * 3 + [0.4] * 3, rtol=1e-6)
    ended = np.zeros(6, bool)
    for _ in range(200):
        previous = rows
        rows, reward, term, trunc, _ = env.step(np.zeros((6, 4)))
        assert np.isfinite(rows).all() and np.isfinite(env.privileged).all()
        restarted = ended
        if restarted.any():  # a new episode: the window holds the first observation again, no action
            np.testing.assert_array_equal(rows[restarted, 12:24], rows[restarted, :12])
        else:
            np.testing.assert_array_equal(rows[:, 12:24], previous[:, :12])  # o_(t-1) is what it acted on
        ended = term | trunc
    assert ended is not None


# ----------------------------------------------------------------------------- the learner
def _weights(agent):
    return [p.detach().clone() for p in agent.actor.parameters()] + [p.detach().clone() for p in agent.critics.parameters()]


def test_a_checkpointed_course_restores_into_a_fresh_one_whatever_it_drew():
    """A run's environment, its motor-delay filter per vehicle once the curriculum draws delays,
    goes back into the fresh environment a resume builds (whose filter is one shared number)."""
    from quadrl.rl import state_tree

    run = AdaptiveTrainingEnv(6, SHORT)
    run.set_progress(1.0)
    run.reset(seed=4)
    for _ in range(200):
        run.step(np.zeros((6, 4)))
    assert np.ndim(run.parts[0][0].core.effects["motor_delay"]._filter.blend) > 0
    fresh = AdaptiveTrainingEnv(6, SHORT)
    fresh.set_progress(0.0)
    fresh.reset(seed=4)
    assert np.ndim(fresh.parts[0][0].core.effects["motor_delay"]._filter.blend) == 0
    restored = state_tree.restore(fresh, state_tree.capture(run))
    a, b = run.step(np.full((6, 4), 0.1)), restored.step(np.full((6, 4), 0.1))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_adaptive_training_resumes_exactly_and_writes_its_policy(tmp_path):
    config = TrainConfig("adaptive", TINY, seed=1, test_every=3, checkpoint_every=2, adaptive=SHORT)
    whole = train(config, tmp_path / "a", progress=False)
    part = train(config, tmp_path / "b", progress=False, stop_after_episodes=3)
    resumed = train(config, tmp_path / "b", resume=True, progress=False)
    assert resumed.episodes == whole.episodes and resumed.env_steps == whole.env_steps
    assert resumed.gradient_steps == whole.gradient_steps > 0 and part.episodes < whole.episodes
    for a, b in zip(_weights(whole.agent), _weights(resumed.agent)):
        assert torch.equal(a, b)
    assert whole.agent.critics.weights[0].shape[1] == SHORT.input_width + PRIVILEGED_WIDTH + 4  # privileged critics
    assert whole.agent.actor.body[0].in_features == SHORT.input_width  # the actor sees no privileged truth
    assert {"test_success", "agile_test_success"} <= set(whole.metrics[-1])

    from quadrl import controllers

    c = controllers.load("adaptive", policy=tmp_path / "a" / "policy.safetensors", integral=False)
    assert c.history == 3 and c.metadata["adaptive"]["leg_s"] == 1.0
    _flies_like_its_window(c)


def _flies_like_its_window(c, steps=20):
    """The controller's actions are the actor's on the window rows built from what it saw (the
    window of training, :class:`HistoryWindow`, built here by hand)."""
    rng = np.random.default_rng(0)
    n = 3
    c.reset(n, 1 / 40)
    own = HistoryWindow(n, c.history, 1 / 40)
    targets = Targets(np.zeros((n, 3)), np.zeros(n), np.zeros(n, bool))
    for t in range(steps):
        obs = rng.normal(0.0, 0.2, (n, 12)).astype(np.float32)
        action = c.act(obs, targets)
        if t == 0:
            own.reset(np.arange(n), obs)
        with torch.no_grad():
            expected = c.actor.deterministic(torch.from_numpy(own.inputs(obs))).numpy()
        own.push(obs, expected)
        np.testing.assert_allclose(action, expected, atol=2e-6)


def test_the_adaptive_controller_needs_two_families():
    with pytest.raises(ValueError, match="num_envs = 1: the adaptive controller trains on two vehicle families"):
        TrainConfig("adaptive", SACConfig(num_envs=1))
    with pytest.raises(ValueError, match=r"the adaptive settings \(--history\) are for controller = 'adaptive'"):
        TrainConfig("fully-learned", adaptive=AdaptiveConfig())


@pytest.mark.parametrize("argv, message", [
    (["--controller", "adaptive", "--history", "65"], "--history = 65 must be an integer in [0, 64]"),
    (["--controller", "fully-learned", "--history", "4"], "--history is for the adaptive controller only"),
])
def test_cli_history_is_checked_in_one_line(argv, message, capsys):
    from quadrl.cli import main

    try:
        code = main(["train", *argv, "--episodes", "1"])
    except SystemExit as stop:
        code = stop.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and message in err[-1] and not any("Traceback" in line for line in err), err


@pytest.mark.parametrize("text, message", [
    ('{"ranges": {"noise": {"lo": 0.0, "hi": 0.9}}}', "ranges['noise'] = [0, 0.9] must lie in [0, 0.5]"),
    ('{"ranges": {"noise": {"lo": 0.0}}}', "must give lo and hi, and may give p and log"),
    ('{"ranges": [1]}', "ranges = [1] must map effect names"),
    ('{"agile_ranges": {"noise": {"hi": 0.1}}}', "agile_ranges['noise'] = {'hi': 0.1} must give lo and hi"),
    ('{"histroy": 3}', "unknown field(s) ['histroy']"),
    ('{"agile_share": 2}', "agile_share = 2 must be a number in [0, 1]"),
    ("[1]", "must hold a JSON object of AdaptiveConfig fields"),
    ("{x", "is not a readable JSON file"),
    (None, "does not exist"),
])
def test_cli_adaptive_config_files_are_checked_in_one_line(text, message, tmp_path, capsys):
    from quadrl.cli import main

    path = tmp_path / "config.json"
    if text is not None:
        path.write_text(text)
    try:
        code = main(["train", "--controller", "adaptive", "--adaptive-config", str(path), "--out", str(tmp_path / "run")])
    except SystemExit as stop:
        code = stop.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and message in err[-1] and str(path) in err[-1] and len(err) == 1, err
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())


def test_cli_adaptive_config_file_is_what_trains(tmp_path):
    from quadrl.cli import adaptive_config_file

    path = tmp_path / "config.json"
    path.write_text('{"history": 2, "agile_share": 0.25, "ranges": {"noise": {"lo": 0.0, "hi": 0.1, "p": 0.5}}}')
    config = adaptive_config_file(str(path), None)
    assert config.history == 2 and config.agile_share == 0.25 and config.ranges["noise"] == Range(0.0, 0.1, 0.5)
    assert config.ranges["wind"] == AdaptiveConfig().ranges["wind"]  # the rest default
    assert adaptive_config_file(str(path), 5).history == 5  # --history wins
    assert AdaptiveConfig.from_dict(config.to_dict()) == config


def test_a_transition_budget_and_per_transition_updates(tmp_path):
    from dataclasses import replace

    sac = replace(TINY, env_steps=1500, gradient_steps_per_episode=0, gradient_steps_per_step=0.25)
    state = train(TrainConfig("adaptive", sac, seed=0, test_every=100, checkpoint_every=100, adaptive=SHORT), tmp_path, progress=False)
    assert 1500 <= state.env_steps < 1500 + sac.num_envs
    # Updates start once the random phase has filled the buffer; after that one per four transitions.
    assert state.gradient_steps == pytest.approx((state.env_steps - sac.initial_random_steps) * 0.25, abs=2 * sac.num_envs)
    assert (tmp_path / "policy.safetensors").exists()


@pytest.mark.parametrize("fields, message", [
    ({"gradient_steps_per_episode": 0, "gradient_steps_per_step": 0.0}, "both 0: the learner would never learn"),
    ({"gradient_steps_per_step": -1.0}, r"gradient_steps_per_step = -1.0 must be a number in \[0, 16\]"),
    ({"gradient_steps_per_episode": -2}, r"gradient_steps_per_episode = -2 must be an integer >= 0"),
    ({"env_steps": -5}, r"env_steps = -5 must be an integer >= 0"),
])
def test_bad_update_schedules_get_one_line(fields, message):
    with pytest.raises(ValueError, match=message):
        SACConfig(**fields)


def test_cli_takes_one_budget(capsys):
    from quadrl.cli import main

    try:
        code = main(["train", "--controller", "adaptive", "--episodes", "3", "--env-steps", "100"])
    except SystemExit as stop:
        code = stop.code
    assert code == 2 and "--episodes and --env-steps are two budgets: give one of them" in capsys.readouterr().err


def test_rewards_are_per_50_ms_at_every_rate_and_a_crash_stays_minus_80():
    config = AdaptiveConfig(ranges={k: Range(r.lo, r.hi, p=0.0, log=r.log) for k, r in AdaptiveConfig().ranges.items()})
    env = RandomizedVectorEnv(8, "agile", 100.0, config)
    env.reset(seed=0)
    core = env.core
    action = np.zeros((8, 4))
    action[:4, :2] = 1.0  # half of them flip over
    crashed = False
    for _ in range(300):
        resetting = env._needs_reset.copy()  # these start anew this step: reward 0
        _, reward, term, _, _ = env.step(action)
        m = core.measurement
        expected = (config.survival_bonus - (1.0 * m.error_norm + 0.1 * m.tilt_norm + 0.5 * m.yaw_error_abs)) * 0.2  # 10 ms / 50 ms
        flying = ~resetting & (core.failure == 0)
        np.testing.assert_allclose(reward[flying], expected[flying], rtol=1e-5)
        failed = ~resetting & (core.failure != 0)
        assert np.all(reward[failed] == -80.0)
        crashed |= bool(failed.any())
    assert crashed


def test_the_curriculum_brings_the_effects_in():
    env = AdaptiveTrainingEnv(64, AdaptiveConfig(curriculum=0.5))
    env.set_progress(0.0)
    env.reset(seed=0)
    clean = env.parts[0][0].core.severities()
    assert np.all(clean["noise"] == 0.0) and np.all(clean["motor_delay"] == 0.0) and np.all(clean["inertia_scale"] == 1.0)
    env.set_progress(0.25)
    assert all(e.difficulty == 0.5 for e, _ in env.parts)
    env.set_progress(0.9)
    env.reset(seed=0)
    assert all(e.difficulty == 1.0 for e, _ in env.parts) and env.parts[0][0].core.severities()["noise"].std() > 0.02


def test_the_survival_bonus_fades_after_the_curriculum_and_pays_the_rewards():
    env = AdaptiveTrainingEnv(8, AdaptiveConfig(curriculum=0.5, survival_bonus=0.5, survival_bonus_final=0.1))
    bonus = []
    for fraction in (0.0, 0.5, 0.75, 1.0, 1.2):
        env.set_progress(fraction)
        bonus.append([e.survival_bonus for e, _ in env.parts])
    np.testing.assert_allclose(bonus, [[0.5] * 2, [0.5] * 2, [0.3] * 2, [0.1] * 2, [0.1] * 2])
    part = env.parts[0][0]
    part.reset(seed=0)
    hover = np.zeros((part.num_envs, 4))
    part.step(hover)
    _, reward, _, _, _ = part.step(hover)
    m, scale = part.core.measurement, part.core.dt / 0.05
    np.testing.assert_allclose(reward, (0.1 - (1.0 * m.error_norm + 0.1 * m.tilt_norm + 0.5 * m.yaw_error_abs)) * scale, rtol=1e-5)
    kept = AdaptiveTrainingEnv(8, AdaptiveConfig(survival_bonus=0.5, survival_bonus_final=None))  # None: the bonus stays
    kept.set_progress(1.0)
    assert all(e.survival_bonus == 0.5 for e, _ in kept.parts)
    assert AdaptiveConfig().survival_bonus_final == 0.1  # the default fades it, as the shipped policy was trained


@pytest.mark.parametrize("value", [-0.1, 11.0, float("nan"), True, "0.1"])
def test_a_bad_final_survival_bonus_is_one_line(value):
    with pytest.raises(ValueError, match=r"adaptive config: survival_bonus_final = .* must be null or a number in \[0, 10\]"):
        AdaptiveConfig(survival_bonus_final=value)


# ----------------------------------------------------------------------------- the controller
@pytest.fixture(scope="module")
def random_adaptive_policy(tmp_path_factory):
    """An untrained adaptive actor of window 3 as a policy file (what flies does not matter here)."""
    from quadrl.policy.actor import Actor
    from quadrl.policy.file import save_policy

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("adaptive") / "policy.safetensors"
    save_policy(path, Actor(input_width(3), 4, (32, 32)), {"controller": "adaptive", "hidden": [32, 32], "history": 3})
    return path


def test_every_batch_size_gives_the_same_bits_through_the_window(random_adaptive_policy):
    from quadrl import controllers

    rng = np.random.default_rng(0)
    steps = [rng.normal(0.0, 0.3, (200, 12)) for _ in range(5)]
    targets = Targets(np.zeros((200, 3)), np.zeros(200), np.zeros(200, bool))

    def fly(n):
        c = controllers.load("adaptive", policy=random_adaptive_policy)
        c.reset(n, 1 / 100)
        return [c.act(obs[:n], Targets(*(t[:n] for t in targets))) for obs in steps]

    reference = fly(200)
    for n in (1, 7, 128):
        for got, ref in zip(fly(n), reference):
            np.testing.assert_array_equal(got, ref[:n])


def test_the_shipped_adaptive_policy_records_what_it_was_trained_on():
    import json

    from quadrl import controllers
    from quadrl.controllers.learned import shipped_policy_path

    path = shipped_policy_path("adaptive")
    controller = controllers.load("adaptive")
    provenance = json.loads(path.with_suffix(".json").read_text())
    trained_on = AdaptiveConfig.from_dict(provenance["adaptive"])  # a valid config, as trained
    assert controller.history == trained_on.history == controller.metadata["history"] >= 1
    assert provenance["controller"] == "adaptive" and provenance["preset"] == "adaptive"
    assert provenance["env_steps"] >= 1_000_000 and provenance["command"].startswith("quadrl train --controller adaptive")
    with open(path.with_suffix(".metrics.csv")) as f:  # the shipped run's curve ends where the policy was written
        assert int(f.read().splitlines()[-1].split(",")[1]) == provenance["env_steps"]


def test_a_missing_adaptive_policy_file_is_one_line(monkeypatch, tmp_path):
    from quadrl import controllers
    from quadrl.controllers import learned

    monkeypatch.setattr(learned, "shipped_policy_path", lambda name: tmp_path / f"{name}.safetensors")
    with pytest.raises(ValueError, match=r"no 'adaptive' policy is shipped yet: train one with `quadrl train --controller adaptive`"):
        controllers.load("adaptive")


def test_a_policy_file_with_a_window_that_does_not_fit_is_refused(random_adaptive_policy, tmp_path):
    import json
    import struct

    from quadrl.policy.file import load_policy

    data = random_adaptive_policy.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    meta = json.loads(header["__metadata__"]["quadrl"])
    for history, message in ((4, r"maps 61 observations to 4 actions, not 77 to 4"), (99, r"has an adaptive window that is not one")):
        meta2 = {**meta, "history": history}
        header["__metadata__"]["quadrl"] = json.dumps(meta2)
        raw = json.dumps(header).encode()
        raw += b" " * (-len(raw) % 8)
        bad = tmp_path / f"h{history}.safetensors"
        bad.write_bytes(struct.pack("<Q", len(raw)) + raw + data[8 + n :])
        with pytest.raises(ValueError, match=message):
            load_policy(bad)


# ------------------------------------------------------------------ the integral in training
def test_training_with_the_integral_feeds_the_actor_the_shifted_error():
    from dataclasses import replace

    from quadrl.policy.integral import POSITION_INTEGRAL_GAIN

    config = AdaptiveConfig(history=2, leg_s=0.5)
    on, off = AdaptiveTrainingEnv(8, replace(config, integral=True)), AdaptiveTrainingEnv(8, config)
    rows_on, _ = on.reset(seed=3)
    rows_off, _ = off.reset(seed=3)
    rng = np.random.default_rng(0)
    restarted_seen, largest = False, 0.0
    for step in range(160):  # past the 1.5 s episodes of the 40 Hz family: restarts included
        action = rng.uniform(-0.05, 0.05, (8, 4))
        restarting = [np.flatnonzero(env._needs_reset) for env, _ in on.parts]
        rows_on, *_ = on.step(action)
        rows_off, *_ = off.step(action)
        value = np.concatenate([i.value for i in on.integrals])
        largest = max(largest, float(np.abs(value).max()))
        # the same flights (the integral changes what the actor reads, not the vehicles) ...
        np.testing.assert_array_equal(rows_on[:, 3:12], rows_off[:, 3:12])
        # ... and the actor reads e + I, as the flying controller computes it
        np.testing.assert_allclose(rows_on[:, :3], rows_off[:, :3] + value, atol=1e-6)
        for (env, _), index, integral in zip(on.parts, restarting, on.integrals):
            if index.size:  # a new episode starts its integral afresh: one step of it at most
                restarted_seen = True
                assert np.all(np.abs(integral.value[index]) <= POSITION_INTEGRAL_GAIN * env.core.dt * 0.3 + 1e-12)
    assert restarted_seen and largest > 0
    assert all(i is None for i in off.integrals)


def test_the_integral_setting_is_checked_and_recorded():
    with pytest.raises(ValueError, match="adaptive config: integral = 'yes' must be true or false"):
        AdaptiveConfig(integral="yes")
    config = AdaptiveConfig(integral=True)
    assert AdaptiveConfig.from_dict(config.to_dict()) == config and config.to_dict()["integral"] is True


def test_the_step_cost_benchmark_runs_on_the_shipped_policies():
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "policy_step_cost.py"
    out = subprocess.run([sys.executable, str(script), "--calls", "3"], capture_output=True, text=True, timeout=120, check=True).stdout
    lines = out.strip().splitlines()
    assert lines[0].startswith("fully-learned  input  12") and lines[1].startswith("adaptive       input 141")
    assert float(lines[-1].removeprefix("adaptive_network_us_per_step: ")) > 0


def test_mirror_half_mirrors_half_the_transitions_and_nothing_else():
    """``AdaptiveConfig.mirror``: the rows chosen get the half-turn image of the actor's rows (both
    of them), the motors relabelled, the force's x, y negated and the efficiencies relabelled; the
    others, the rewards, terminations and discounts stay."""
    from quadrl.policy.symmetry import ACTION_SOURCE, mirror_rows, mirror_table
    from quadrl.rl.adaptive import mirror_half, privileged_mirror

    rng = np.random.default_rng(5)
    n, width = 400, SHORT.input_width
    original = {"obs": rng.normal(size=(n, width)), "next_obs": rng.normal(size=(n, width)), "action": rng.uniform(-1, 1, (n, 4)),
                "reward": rng.normal(size=n), "terminated": (rng.random(n) < 0.1) * 1.0, "discount": rng.random(n),
                "privileged": rng.normal(size=(n, PRIVILEGED_WIDTH)), "next_privileged": rng.normal(size=(n, PRIVILEGED_WIDTH))}
    original = {k: np.asarray(v, np.float32) for k, v in original.items()}
    batch = mirror_half({k: torch.from_numpy(v.copy()) for k, v in original.items()}, SHORT.history, np.random.default_rng(0))
    got = {k: v.numpy() for k, v in batch.items()}
    changed = np.any(got["action"] != original["action"], axis=1)
    assert 0.4 < changed.mean() < 0.6
    table = mirror_table(SHORT.history)
    for key in ("obs", "next_obs"):
        np.testing.assert_array_equal(got[key][changed], mirror_rows(original[key][changed], table))
        np.testing.assert_array_equal(got[key][~changed], original[key][~changed])
    np.testing.assert_array_equal(got["action"][changed], original["action"][changed][:, ACTION_SOURCE])
    source, sign = privileged_mirror()
    for key in ("privileged", "next_privileged"):
        np.testing.assert_array_equal(got[key][changed], original[key][changed][:, source] * sign)
        np.testing.assert_array_equal(got[key][~changed], original[key][~changed])
    assert list(sign[9:12]) == [-1, -1, 1] and list(source[12:16]) == [14, 15, 12, 13]  # force x, y; motors 1 <-> 3, 2 <-> 4
    for key in ("reward", "terminated", "discount"):
        np.testing.assert_array_equal(got[key], original[key])


def test_training_with_the_mirror_trains_and_records_it(tmp_path):
    mirrored = AdaptiveConfig(history=3, leg_s=1.0, mirror=True)
    config = TrainConfig("adaptive", TINY, seed=1, test_every=3, checkpoint_every=2, adaptive=mirrored)
    state = train(config, tmp_path / "m", progress=False)
    plain = train(TrainConfig("adaptive", TINY, seed=1, test_every=3, checkpoint_every=2, adaptive=SHORT), tmp_path / "p", progress=False)
    assert state.gradient_steps == plain.gradient_steps > 0
    assert not all(torch.equal(a, b) for a, b in zip(_weights(state.agent), _weights(plain.agent)))  # it trained on other batches
    from quadrl import controllers

    c = controllers.load("adaptive", policy=tmp_path / "m" / "policy.safetensors")
    assert c.metadata["adaptive"]["mirror"] is True and c.symmetry is None  # trained with it; flown as the file says
    with pytest.raises(ValueError, match="mirror = 'yes' must be true or false"):
        AdaptiveConfig(mirror="yes")
    with pytest.raises(ValueError, match="balanced_lift = 1 must be true or false"):
        AdaptiveConfig.from_dict({"balanced_lift": 1})


@pytest.mark.parametrize("vehicles, hz", [("training", 40.0), ("agile", 100.0)])
def test_the_privileged_mirror_is_the_mirrored_flights_truth(vehicles, hz):
    """Vehicle 1 flies vehicle 0's flight turned by pi about the target's vertical: its start
    mirrored, its faulty motor relabelled (motor 1 <-> 3, 2 <-> 4), its steady wind turned, its
    motor commands relabelled. Its observation is vehicle 0's under the mirror table and its
    privileged truth vehicle 0's under :func:`privileged_mirror` at every step, on both vehicle
    families: the critics' half of ``AdaptiveConfig.mirror`` checked against the physics."""
    from quadrl.envs.core import QuadrotorCore
    from quadrl.envs.tasks import WaypointTask
    from quadrl.policy.symmetry import ACTION_SOURCE, OBS_SIGN
    from quadrl.rl.adaptive import NEUTRAL_EFFECTS, privileged_features, privileged_mirror

    core = QuadrotorCore(WaypointTask(50), 2, CoreConfig(hz, vehicles, dict(NEUTRAL_EFFECTS)))  # every effect, as in training
    core.seed(0, 3)
    core.reset(np.array([0]))
    drawn = {k: np.repeat(getattr(core.vehicles, k)[0], 2) for k in ("d", "r", "L", "m")}
    if core.vehicles.agile[0]:
        drawn["f"] = np.repeat(core.vehicles.motor_fraction[0], 2)
    start, euler = np.array([0.4, -0.3, 0.2]), np.array([0.1, -0.05, 0.3])
    faulty = 1  # motor 2 of vehicle 0, so motor 4 of its image
    core.reset(np.array([0, 1]), {
        "vehicle": drawn, "position": np.stack([start, start * [-1, -1, 1]]), "euler": np.stack([euler, euler * [-1, -1, 1]]),
        "disturbances": {"motor_fault": {"efficiency": 0.6, "motor": [faulty + 1, ACTION_SOURCE[faulty] + 1]},
                         "wind": {"mean": [[0.08, -0.05, 0.01], [-0.08, 0.05, 0.01]]}}})
    source, sign = privileged_mirror()
    rng = np.random.default_rng(4)
    for step in range(30):
        obs, truth = core.observe(), privileged_features(core)
        np.testing.assert_allclose(obs[1], obs[0] * OBS_SIGN, atol=1e-7, err_msg=f"observation, step {step}")
        np.testing.assert_allclose(truth[1], truth[0][source] * sign, atol=1e-6, err_msg=f"privileged truth, step {step}")
        action = rng.uniform(-0.2, 0.2, 4)
        core.step(np.stack([action, action[ACTION_SOURCE]]))
    assert truth[0][12 + faulty] == pytest.approx(0.6) and truth[1][12 + ACTION_SOURCE[faulty]] == pytest.approx(0.6)


def _first_leg_flights(seed: int, family: str = "paper", **config):
    """The fully learned pilot on 16 quiet training-course vehicles of ``family`` (every effect off)
    for 190 steps at 40 Hz, inside the first 5 s leg (the target stays at the origin): per step the
    rewards, which vehicles were flying, and the true measurement's observation and target distance."""
    from quadrl import controllers

    quiet = {k: Range(r.lo, r.hi, p=0.0, log=r.log) for k, r in AdaptiveConfig().ranges.items()}
    env = RandomizedVectorEnv(16, family, 40.0, AdaptiveConfig(ranges=quiet, **config))
    obs, _ = env.reset(seed=seed)
    pilot = controllers.load("fully-learned", integral=False)
    pilot.reset(16, env.core.dt)
    targets = Targets(np.zeros((16, 3)), np.zeros(16), np.ones(16, bool))
    rows = {"reward": [], "flying": [], "obs": [], "distance": [], "steady": []}
    for _ in range(190):
        fresh = env._needs_reset.copy()
        obs, reward, _, _, _ = env.step(pilot.act(obs, targets))
        targets = Targets(targets.position, targets.yaw, np.zeros(16, bool))
        m = env.core.measurement
        for key, value in (("reward", reward), ("flying", ~fresh & (env.core.failure == 0)), ("obs", m.obs.copy()),
                           ("distance", m.error_norm.copy()), ("steady", steady_at_target(env.core))):
            rows[key].append(value)
    return {k: np.array(v) for k, v in rows.items()}


def _rms(obs, columns):
    return np.sqrt(np.mean(obs[..., columns] ** 2, axis=-1))


def test_the_arrival_bonus_pays_at_the_target_as_the_payload_course_counts_it():
    """With ``arrival_bonus`` b a flying vehicle earns b per 50 ms more exactly at the steps the
    payload course would count its waypoint reached; the flights themselves are the same."""
    plain, paid = _first_leg_flights(3), _first_leg_flights(3, arrival_bonus=2.0)
    by_hand = (plain["distance"] <= 0.15) & (_rms(plain["obs"], EULER_ERROR) <= 0.15) & (_rms(plain["obs"], BODY_RATES) <= 0.15)
    np.testing.assert_array_equal(plain["steady"], by_hand)
    np.testing.assert_array_equal(plain["obs"], paid["obs"])  # the bonus changes the reward, not the flight
    flying = plain["flying"]
    assert 0.2 < by_hand[flying].mean() < 0.95  # the pilot arrives during the leg: both cases occur
    np.testing.assert_allclose((paid["reward"] - plain["reward"])[flying], (2.0 * 0.5 * by_hand)[flying], atol=1e-5)  # 25 ms / 50 ms


def test_the_rate_penalty_charges_body_rates_only_near_the_target():
    """With ``rate_penalty`` k a flying vehicle pays k x (body-rate RMS) per 50 ms more while within
    0.15 m of its target and nothing elsewhere; the flights themselves are the same."""
    plain, charged = _first_leg_flights(4), _first_leg_flights(4, rate_penalty=3.0)
    by_hand = np.where(plain["distance"] <= 0.15, _rms(plain["obs"], BODY_RATES), 0.0)
    np.testing.assert_array_equal(plain["obs"], charged["obs"])  # the penalty changes the reward, not the flight
    flying = plain["flying"]
    assert 0.1 < (by_hand[flying] > 0).mean() < 0.95  # both near and far occur
    np.testing.assert_allclose((charged["reward"] - plain["reward"])[flying], (-3.0 * 0.5 * by_hand)[flying], atol=1e-5)


def test_the_agile_error_weight_charges_the_agile_family_alone():
    """With ``agile_error_weight`` w a flying agile vehicle pays (w - 1) x its target distance per
    50 ms more; the paper's vehicles' rewards and every flight are unchanged."""
    plain, charged = _first_leg_flights(5, "agile"), _first_leg_flights(5, "agile", agile_error_weight=3.0)
    np.testing.assert_array_equal(plain["obs"], charged["obs"])  # the weight changes the reward, not the flight
    flying = plain["flying"]
    assert flying.mean() > 0.3 and plain["distance"][flying].max() > 0.1  # flights away from the target occur
    np.testing.assert_allclose((charged["reward"] - plain["reward"])[flying], (-2.0 * 0.5 * plain["distance"])[flying], atol=1e-5)
    np.testing.assert_array_equal(_first_leg_flights(5)["reward"], _first_leg_flights(5, agile_error_weight=3.0)["reward"])


@pytest.mark.parametrize("value", [0.0, 10.5, float("nan"), True])
def test_a_bad_agile_error_weight_is_one_line(value):
    with pytest.raises(ValueError, match=r"adaptive config: agile_error_weight = .* must be a number in \[0.1, 10\]"):
        AdaptiveConfig(agile_error_weight=value)


@pytest.mark.parametrize("value", [-0.1, 11.0, float("nan"), True, "1"])
def test_a_bad_arrival_bonus_is_one_line(value):
    with pytest.raises(ValueError, match=r"adaptive config: arrival_bonus = .* must be a number in \[0, 10\]"):
        AdaptiveConfig(arrival_bonus=value)


def test_training_the_averaged_controller_resumes_exactly_and_ships_its_symmetry(tmp_path):
    """``AdaptiveConfig.symmetry``: the learner's policy is the network averaged over the group
    (collection, targets, loss, the warm start's anchor), a resumed run ends with the same bits, and
    the policy file asks to be flown averaged; the controller's action is the learner's
    deterministic one on the same rows. A bad name is one line."""
    from quadrl import controllers
    from quadrl.policy.actor import SymmetricActor

    averaged = AdaptiveConfig(history=3, leg_s=1.0, symmetry="half-turn+diagonals")
    train(TrainConfig("adaptive", TINY, seed=1, test_every=3, checkpoint_every=2, adaptive=SHORT), tmp_path / "p", progress=False)
    warm = TrainConfig("adaptive", replace(TINY, prior_weight=0.3), seed=1, test_every=3, checkpoint_every=2, adaptive=averaged,
                       init_policy=str(tmp_path / "p" / "policy.safetensors"))
    whole = train(warm, tmp_path / "a", progress=False)
    train(warm, tmp_path / "b", progress=False, stop_after_episodes=3)
    resumed = train(warm, tmp_path / "b", resume=True, progress=False)
    assert isinstance(whole.agent.policy, SymmetricActor) and isinstance(resumed.agent.prior, SymmetricActor)
    for a, b in zip(_weights(whole.agent), _weights(resumed.agent)):
        assert torch.equal(a, b)

    c = controllers.load("adaptive", policy=tmp_path / "a" / "policy.safetensors", integral=False)
    assert c.symmetry == "half-turn+diagonals" and c.metadata["adaptive"]["symmetry"] == "half-turn+diagonals"
    rows = np.random.default_rng(0).normal(0, 0.3, (5, averaged.input_width)).astype(np.float32)
    with torch.no_grad():
        learner = whole.agent.policy.deterministic(torch.from_numpy(rows)).numpy()
    np.testing.assert_allclose(c.actions(rows), learner, atol=2e-6)
    with pytest.raises(ValueError, match="symmetry = 'mirror' must be one of"):
        AdaptiveConfig(symmetry="mirror")


# ----------------------------------------------------------------------------- the teacher (round 14)
def test_the_teacher_teaches_the_paper_vehicles_with_a_weak_motor_and_no_latency():
    """``taught_rows`` reads the privileged truth: the paper's rate, a motor below 1, no latency, the
    teacher's noise, motor delay and wind; the same answer from numpy and torch."""
    from quadrl.rl.adaptive import taught_rows

    priv = np.zeros((9, PRIVILEGED_WIDTH), np.float32)
    priv[:, 12:16] = 1.0
    priv[:, 17] = [1.0, 1.0, 0.4, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]  # 40 Hz but for row 2's 100 Hz
    priv[[0, 2, 3, 4, 5, 6, 7, 8], 13] = 0.5  # a weak motor 2 (row 1 has none)
    priv[3, 14] = 0.9
    priv[4, 8] = 0.25  # a latency of one step at 40 Hz
    priv[5, 6], priv[6, 7], priv[7, 9:11] = 1.5, 0.85, (1.0, 1.0)  # noise 0.15, motor delay 0.85, 0.14 weights of wind
    priv[8, 6], priv[8, 7], priv[8, 9] = 1.0, 0.8, 1.0  # noise 0.1, delay 0.8, 0.1 weights: the teacher's edge
    expected = [True, False, False, True, False, False, False, False, True]
    assert taught_rows(priv, 40.0).tolist() == expected
    assert taught_rows(torch.from_numpy(priv), 40.0).tolist() == expected
    calm = {name: {"lo": 0.0, "hi": 0.0, "p": 0.0} for name in ("latency_s", "noise", "motor_delay", "wind", "gust")}
    env = AdaptiveTrainingEnv(16, AdaptiveConfig(history=2, ranges={"motor_fault": {"lo": 0.5, "hi": 0.5, "p": 1.0}, **calm}))
    env.set_progress(1.0)
    env.reset(seed=0)
    env.step(np.zeros((16, 4), np.float32))
    # Every vehicle has a weak motor and flies calm; half of them are the paper's, and of those the
    # ones whose fault set in at the start are taught after the first step (a fault's onset is
    # drawn within the episode for half the vehicles).
    paper = env.parts[0][0]
    from_start = paper.core.effects["motor_fault"].values["onset"] == 0.0
    assert 0 < from_start.sum() < 8
    assert taught_rows(env.privileged, 40.0).tolist() == from_start.tolist() + [False] * 8


def _taught_agent(n: int):
    """A small SAC agent anchored to its own start, a random 12-input teacher, and ``n`` observations."""
    from quadrl.policy.actor import Actor
    from quadrl.rl.sac import SAC

    config = replace(TINY, actor_lr=3e-3, critic_lr=1e-4, prior_weight=100.0)
    width = SHORT.input_width
    agent = SAC(config, obs_dim=width, seed=0, privileged_dim=PRIVILEGED_WIDTH)
    torch.manual_seed(5)
    teacher = Actor(12, 4, (16,))
    agent.set_prior({k: v.clone() for k, v in agent.actor.state_dict().items()})
    rng = np.random.default_rng(0)
    return agent, teacher, torch.from_numpy(rng.normal(0, 0.5, (n, SHORT.input_width)).astype(np.float32))


def test_the_teachers_pull_moves_the_actor_to_its_action_on_its_rows_only():
    """``SAC.set_teacher``: on the teacher's rows the actor's deterministic action goes to the
    teacher's action on the observation now (the first 12 columns); the other rows keep the anchor."""
    agent, teacher, obs = _taught_agent(n := 64)
    agent.set_teacher(teacher.state_dict(), (16,), lambda p: p[:, 0] > 0, weight=100.0)
    priv = torch.zeros(n, PRIVILEGED_WIDTH)
    priv[: n // 2, 0] = 1.0  # the first half is taught
    batch = {"obs": obs, "next_obs": obs.clone(), "action": torch.zeros(n, 4), "reward": torch.zeros(n),
             "terminated": torch.zeros(n), "privileged": priv, "next_privileged": priv.clone()}

    def gaps():
        with torch.no_grad():
            mine = agent.actor.deterministic(obs)
            return ((mine - teacher.deterministic(obs[:, :12])).square().mean(1),
                    (mine - agent.prior.deterministic(obs)).square().mean(1))

    to_teacher, _ = gaps()
    for _ in range(200):
        assert agent.update(batch)["taught_share"] == 0.5  # the first half, unfiltered
    after_teacher, after_prior = gaps()
    assert after_teacher[: n // 2].mean() < 0.2 * to_teacher[: n // 2].mean()
    assert after_prior[n // 2:].mean() < 0.2 * after_teacher[n // 2:].mean()


def test_a_weak_only_teacher_pulls_the_weakened_motors_command_and_a_filtered_one_where_the_critics_prefer_it():
    """``teacher_channels="weak"``: on a taught row only the command of the motor whose
    efficiency is below 1 goes to the teacher's, the other three keep the anchor;
    ``teacher_filter``: a row is taught only where the smaller critic values the teacher's action
    above the actor's own."""
    agent, teacher, obs = _taught_agent(n := 64)
    agent.set_teacher(teacher.state_dict(), (16,), lambda p: p[:, 0] > 0, weight=100.0, commands=weak_motors)
    priv = torch.zeros(n, PRIVILEGED_WIDTH)
    priv[:, 12:16] = 1.0
    priv[: n // 2, 0] = 1.0  # the first half is taught, motor 1 (or 2, every other row) weakened
    priv[: n // 2: 2, 13] = 0.5
    priv[1: n // 2: 2, 14] = 0.4
    priv[n // 2:, 13] = 0.5  # not taught: the weak motor alone does not teach
    batch = {"obs": obs, "next_obs": obs.clone(), "action": torch.zeros(n, 4), "reward": torch.zeros(n),
             "terminated": torch.zeros(n), "privileged": priv, "next_privileged": priv.clone()}
    weak = priv[:, 12:16] < 1.0
    weak[n // 2:] = False

    def gaps():
        with torch.no_grad():
            mine = agent.actor.deterministic(obs)
            return (mine - teacher.deterministic(obs[:, :12])).square(), (mine - agent.prior.deterministic(obs)).square()

    to_teacher, _ = gaps()
    for _ in range(200):
        assert agent.update(batch)["taught_share"] == 0.5  # the first half, unfiltered
    after_teacher, after_prior = gaps()
    assert after_teacher[weak].mean() < 0.2 * to_teacher[weak].mean()
    assert after_prior[~weak].mean() < 0.2 * after_teacher[~weak].mean()

    agent.set_teacher(teacher.state_dict(), (16,), lambda p: p[:, 0] > 0, weight=100.0, filtered=True)
    seen = torch.cat([obs, priv], -1)
    taught_action, mine = teacher.deterministic(obs[:, :12]).detach(), agent.actor.deterministic(obs).detach()
    prefer = agent.critics(seen, taught_action).min(0).values > agent.critics(seen, mine).min(0).values
    mask = agent.taught_commands(priv, seen, taught_action, mine)
    assert mask.shape == (n, 4) and torch.equal(mask, (prefer & (priv[:, 0] > 0))[:, None].expand(n, 4))
    assert 0 < mask[:, 0].sum() < n // 2  # the filter keeps some taught rows and drops others


def test_training_with_a_teacher_resumes_exactly_and_records_it(tmp_path):
    """A run taught by a policy file resumes to the same bits (the teacher's tensors travel in the
    checkpoint) and its policy file names the teacher and its hash; a teacher of another input
    width, a missing one and a bad weight are one line each."""
    from quadrl.controllers.learned import shipped_policy_path
    from quadrl.io import file_sha256

    taught = replace(SHORT, teacher="fully-learned", teacher_weight=3.0, teacher_channels="weak", teacher_filter=True,
                     auxiliary_weight=1.0, ranges={"motor_fault": {"lo": 0.4, "hi": 0.9, "p": 1.0}})
    run = TrainConfig("adaptive", TINY, seed=2, test_every=3, checkpoint_every=2, adaptive=taught)
    whole = train(run, tmp_path / "a", progress=False)
    train(run, tmp_path / "b", progress=False, stop_after_episodes=3)
    resumed = train(run, tmp_path / "b", resume=True, progress=False)
    assert resumed.agent.teacher is not None
    for a, b in zip([*_weights(whole.agent), *whole.agent.auxiliary.parameters()],
                    [*_weights(resumed.agent), *resumed.agent.auxiliary.parameters()]):
        assert torch.equal(a, b)
    metrics = (tmp_path / "b" / "metrics.csv").read_text().splitlines()
    assert {"auxiliary_loss", "taught_share"} <= set(metrics[0].split(",")) and len(metrics) > 1
    from quadrl.policy.file import load_policy

    _, meta = load_policy(tmp_path / "a" / "policy.safetensors", "adaptive")
    assert meta["teacher"] == {"policy": "fully-learned", "sha256": file_sha256(shipped_policy_path("fully-learned")), "weight": 3.0,
                               "channels": "weak", "filter": True}
    assert meta["adaptive"]["teacher"] == "fully-learned"

    with pytest.raises(ValueError, match=r"teacher .* reads 61 inputs; a teacher reads SPEC 3's 12-value"):
        train(replace(run, adaptive=replace(taught, teacher=str(tmp_path / "a" / "policy.safetensors"))), tmp_path / "c", progress=False)
    with pytest.raises(ValueError, match="adaptive config: teacher: policy file .* does not exist"):
        train(replace(run, adaptive=replace(taught, teacher=str(tmp_path / "none.safetensors"))), tmp_path / "d", progress=False)
    with pytest.raises(ValueError, match=r"teacher_weight = -1 must be a number in \[0, 100\]"):
        AdaptiveConfig(teacher="fully-learned", teacher_weight=-1)
    with pytest.raises(ValueError, match="teacher = '' must be a policy file"):
        AdaptiveConfig(teacher="")
    with pytest.raises(ValueError, match="teacher_channels = 'one' must be one of 'all', 'weak'"):
        AdaptiveConfig(teacher="fully-learned", teacher_channels="one")
    with pytest.raises(ValueError, match="teacher_filter = 'yes' must be true or false"):
        AdaptiveConfig(teacher="fully-learned", teacher_filter="yes")
    with pytest.raises(ValueError, match=r"auxiliary_weight = 'high' must be a number in \[0, 100\]"):
        AdaptiveConfig(auxiliary_weight="high")


def test_the_auxiliary_head_learns_the_privileged_truth_through_the_actors_hidden_layer():
    """``SAC.set_auxiliary``: the head reads the actor's last hidden layer and learns the batch's
    privileged columns (here two functions of the observation), its error falling as the actor's
    body and the head train together; the actor's body moves with it (the gradient reaches it),
    and an agent without privileged columns is refused one."""
    from quadrl.rl.sac import SAC

    agent, _, obs = _taught_agent(n := 256)
    agent.set_auxiliary(10.0)
    # Every column a function of the observation, as the truth the window shows.
    priv = torch.tanh(obs[:, :PRIVILEGED_WIDTH] @ torch.from_numpy(np.random.default_rng(1).normal(0, 0.5, (PRIVILEGED_WIDTH,) * 2)).float())
    batch = {"obs": obs, "next_obs": obs.clone(), "action": torch.zeros(n, 4), "reward": torch.zeros(n),
             "terminated": torch.zeros(n), "privileged": priv, "next_privileged": priv.clone()}
    plain, _, _ = _taught_agent(n)  # the same agent without the head, the same noise below
    torch.manual_seed(3)
    first = agent.update(batch)["auxiliary_loss"]
    for _ in range(300):
        last = agent.update(batch)["auxiliary_loss"]
    torch.manual_seed(3)
    for _ in range(301):
        assert "auxiliary_loss" not in plain.update(batch)
    assert last < 0.5 * first
    # Only the auxiliary loss tells the two apart: its gradient reaches the actor's body.
    assert any(not torch.allclose(a, b) for a, b in zip(plain.actor.body.parameters(), agent.actor.body.parameters()))
    with pytest.raises(ValueError, match="needs the privileged truth"):
        SAC(TINY, obs_dim=12, seed=0).set_auxiliary(1.0)


def test_the_candidate_scorer_flies_a_run_as_the_shipped_file_and_writes_its_row(tmp_path):
    """``benchmarks/adaptive_candidate.py``: a candidate gets the shipped file's position integral,
    symmetry and motor allocation (its tensors, and an allocation it was trained with, its own), and its figures become one row of docs/adaptive.md's tables."""
    import importlib.util
    from pathlib import Path

    from quadrl.controllers.learned import shipped_policy_path
    from quadrl.pipeline.ship import save_with
    from quadrl.policy.file import load_policy

    spec = importlib.util.spec_from_file_location("adaptive_candidate", Path(__file__).resolve().parents[1] / "benchmarks" / "adaptive_candidate.py")
    scorer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scorer)
    plain = tmp_path / "run" / "policy.safetensors"
    plain.parent.mkdir()
    save_with(shipped_policy_path("adaptive"), "adaptive", {"symmetry": None, "position_integral": None, "motor_allocation": None}, plain)
    flown = scorer.flown_copy(plain, tmp_path / "score" / "flown.safetensors")
    (mine, meta), (theirs, shipped) = load_policy(flown, "adaptive"), load_policy(shipped_policy_path("adaptive"), "adaptive")
    assert meta["symmetry"] == shipped["symmetry"] == "half-turn+diagonals"
    assert meta["position_integral"] == shipped["position_integral"]
    assert meta["motor_allocation"] == shipped["motor_allocation"]
    assert all(torch.equal(mine[k], theirs[k]) for k in theirs)
    looped = tmp_path / "looped" / "policy.safetensors"  # trained with an allocation in its loop: it keeps its own
    looped.parent.mkdir()
    save_with(plain, "adaptive", {"motor_allocation": {"gain_per_s": 1.0}}, looped)
    _, meta = load_policy(scorer.flown_copy(looped, tmp_path / "score-looped" / "flown.safetensors"), "adaptive")
    assert meta["motor_allocation"] == {"gain_per_s": 1.0} and meta["symmetry"] == "half-turn+diagonals"

    run = lambda rate, t, h: {"success_rate": rate, "completion_time_mean": t, "horizontal_error_mean": h, "vertical_error_mean": 0.0}
    figures = {"evaluations": {"course": [run(1.0, 7.583, 0), run(0.98, 7.627, 0)], "waypoint": [run(1, 0, 0.0012), run(1, 0, 0.0009)],
                               "agile-payload": [run(1, 5.851, 0), run(1, 5.914, 0)], "agile-waypoint": [run(1, 0, 0.001), run(1, 0, 0.002)]},
               "weak_motor": {"0.6": 0.89, "0.5": 0.73, "0.4": 0.525, "0.3": 0.17},
               "history_cells": {"latency 4": 0.405, "motor_delay 0.85": 0.97, "noise 0.2": 0.945, "payload 3.5": 0.34, "inertia_scale 0.05": 0.74},
               "criterion": 10, "below_fully_learned": ["motor_fault 0.3", "latency 5"]}
    assert scorer.table_row("filter", figures) == (
        "| filter | 100%, 7.58 s; 98%, 7.63 s | 0.001; 0.001 m | 5.85; 5.91 s | 0.001; 0.002 m | 89 / 73 / 52.5 / 17% | "
        "40.5 / 97 / 94.5 / 34 / 74% | 10 | 0.3; latency 5 |")


# ----------------------------------------------------------------------------- the allocation in the loop
@pytest.mark.parametrize("block, message", [
    ([0.5], "motor_allocation must be an object"),
    ({"gain": 0.5}, r"unknown field\(s\) \['gain'\]"),
    ({"band": 0.7}, r"motor_allocation.band = 0.7 must be a number in \[0, 0.5\)"),
    ({"floor": 1.0}, r"motor_allocation.floor = 1.0 must be a number in \(0, 1\)"),
])
def test_a_bad_training_allocation_is_one_line(block, message):
    with pytest.raises(ValueError, match=message):
        AdaptiveConfig(motor_allocation=block)


def test_the_allocation_in_the_loop_sends_what_a_flying_allocation_would():
    """Trained with ``motor_allocation``, the vehicles are sent the actor's actions re-scaled as the
    flying controller re-scales them (a :class:`MotorAllocation` fed the same actions and the
    observations they answer, reset where an episode restarts), and the actor's window holds its
    own actions: the same environment without the allocation, sent those commands, flies bit for bit alike."""
    from quadrl.policy.allocation import AllocationSettings, MotorAllocation

    settings = {"gain_per_s": 2.0, "band": 0.05, "yaw_free": True}
    faulty = replace(SHORT, ranges={"motor_fault": Range(0.3, 0.6, 1.0)})
    looped, plain = AdaptiveTrainingEnv(6, replace(faulty, motor_allocation=settings)), AdaptiveTrainingEnv(6, faulty)
    by_hand = [MotorAllocation(env.num_envs, env.core.dt, AllocationSettings(**settings)) for env, _ in plain.parts]
    rows_l, _ = looped.reset(seed=3)
    rows_p, _ = plain.reset(seed=3)
    rng = np.random.default_rng(0)
    moved = restarted_any = False
    for _ in range(300):
        actions = np.clip(rng.normal(0.0, 0.05, (6, 4)) + np.array([0.3, 0.0, 0.0, 0.0]), -1, 1)
        sent, start = [], 0
        for (env, _), alloc, seen in zip(plain.parts, by_hand, plain._last_obs):
            a = actions[start:start + env.num_envs]
            start += env.num_envs
            restarting = np.flatnonzero(env._needs_reset)
            sent.append(alloc.allocate(a, seen))
            if restarting.size:
                alloc.reset(restarting)
                restarted_any = True
        rows_l, reward_l, term_l, trunc_l, _ = looped.step(actions)
        rows_p, reward_p, term_p, trunc_p, _ = plain.step(np.concatenate(sent))
        moved |= bool((np.concatenate([a.estimate for a in by_hand]) < 0.9).any())
        np.testing.assert_array_equal(reward_l, reward_p)
        np.testing.assert_array_equal(term_l | trunc_l, term_p | trunc_p)
        # the windows differ only in the action each holds: the actor's own there, what was sent here
        actions_at = slice(12 + 12 * SHORT.history, 12 + 16 * SHORT.history)
        np.testing.assert_array_equal(rows_l[:, : actions_at.start], rows_p[:, : actions_at.start])
        np.testing.assert_array_equal(rows_l[:, actions_at.stop :], rows_p[:, actions_at.stop :])
    for mine, theirs in zip(looped.allocations, by_hand):
        np.testing.assert_array_equal(mine.state(), theirs.state())
    assert moved and restarted_any
    newest_action = slice(12 + 12 * SHORT.history, 16 + 12 * SHORT.history)
    running = ~(term_l | trunc_l)
    np.testing.assert_array_equal(rows_l[running, newest_action], actions.astype(np.float32)[running])
    assert not np.array_equal(rows_l[running, newest_action], rows_p[running, newest_action])


def test_a_policy_trained_with_the_allocation_flies_with_it(tmp_path):
    config = TrainConfig("adaptive", replace(TINY, episodes=2), seed=1, test_every=2, checkpoint_every=2,
                         adaptive=replace(SHORT, motor_allocation={"band": 0.05}))
    train(config, tmp_path / "run", progress=False)
    from quadrl import controllers

    c = controllers.load("adaptive", policy=tmp_path / "run" / "policy.safetensors")
    assert c.allocation_settings is not None and c.allocation_settings.band == 0.05
    assert c.allocation_settings.gain_per_s == 0.25  # the fields not given are the module's


def test_training_with_the_allocation_in_the_loop_resumes_exactly(tmp_path):
    """The allocation's estimates are part of the training environment: a run stopped and resumed
    from its checkpoint trains to the same weights as one that never stopped."""
    looped = replace(SHORT, motor_allocation={"gain_per_s": 2.0, "band": 0.05}, ranges={"motor_fault": Range(0.3, 0.6, 1.0)})
    config = TrainConfig("adaptive", TINY, seed=1, test_every=3, checkpoint_every=2, adaptive=looped)
    whole = train(config, tmp_path / "a", progress=False)
    train(config, tmp_path / "b", progress=False, stop_after_episodes=3)
    resumed = train(config, tmp_path / "b", resume=True, progress=False)
    assert resumed.env_steps == whole.env_steps and resumed.gradient_steps == whole.gradient_steps
    for a, b in zip(_weights(whole.agent), _weights(resumed.agent)):
        assert torch.equal(a, b)
