"""The adaptive controller's training course: three legs to targets in the 1 m ball, with the
vehicle's mass changing in flight (issue 13: "mid-flight mass changes inside training episodes;
the payload is the test, not the training").

An episode of ``legs * steps_per_leg`` steps [chosen: 3 legs of 5 s]: the vehicle starts as in the
waypoint task (uniform in the 1 m ball around the first target, or the ball of ``start_radius``, at
rest, the paper's start attitude; the first target the origin, or uniform in the ball of
``first_target_radius``), and at the start of each later leg the target jumps by up to
``jump_radius`` (1 m by default; uniform in that ball around the last target, kept within 1 m of
the origin, where the payload course's waypoints lie). With probability ``pickup_probability``
the second leg starts by taking on a load, the mass multiplied by a factor uniform in
``[1, 1 + max_load]`` and the hub grown by 0.1 m as the payload course's pick-up; with probability
``drop_probability`` the third leg starts by dropping it again. As on the payload
course the controller sees the target error clipped to 1 m. Running out of time ends the episode
as planned (not a failure); leaving the box or tilting past 90 degrees fails it (the core).

Each vehicle's schedule comes from its own episode generator, drawn with its start.
"""

from __future__ import annotations

import numpy as np

from quadrl.envs.core import QuadrotorCore
from quadrl.envs.observation import clip_target_error
from quadrl.envs.tasks import spawn_attitude, uniform_in_ball


class TrainingCourseTask:
    name = "training-course"
    time_up_is_failure = False
    START_RADIUS_M = 1.0  # as the waypoint task [paper 4.1.1]
    TARGET_RADIUS_M = 1.0  # [chosen] the payload course's waypoints are 0.99 m from the origin
    JUMP_RADIUS_M = 1.0
    """A new target lies at most 1 m from the last by default [chosen]: the waypoint task's start
    distance. With longer jumps (up to 2 m) from the start a leg cost more than the crash penalty
    and both trial runs learned to crash (the reward is on the unclipped error); ``jump_radius``
    sets it (the payload course's legs 2 and 3 are 1.98 m)."""
    OBSERVED_ERROR_MAX_M = 1.0  # as the payload course [paper 4.2]
    HUB_EXTRA_M = 0.1  # as the payload course's pick-up [paper 4.2]
    LEGS = 3  # [chosen] as the payload course's three legs [paper 4.2]

    def __init__(self, steps_per_leg: int, max_load: float = 1.0, pickup_probability: float = 0.75,
                 drop_probability: float = 0.5, jump_radius: float = JUMP_RADIUS_M, first_target_radius: float = 0.0,
                 start_radius: float = START_RADIUS_M):
        if not isinstance(steps_per_leg, (int, np.integer)) or isinstance(steps_per_leg, bool) or steps_per_leg < 1:
            raise ValueError(f"steps_per_leg = {steps_per_leg!r} must be a whole number of control steps >= 1")
        for name, value, lo, hi in (("max_load", max_load, 0.0, 3.0), ("pickup_probability", pickup_probability, 0.0, 1.0),
                                    ("drop_probability", drop_probability, 0.0, 1.0), ("jump_radius", jump_radius, 0.1, 2.0),
                                    ("first_target_radius", first_target_radius, 0.0, self.TARGET_RADIUS_M),
                                    ("start_radius", start_radius, 0.05, self.START_RADIUS_M)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not lo <= value <= hi:
                raise ValueError(f"{name} = {value!r} must be a number in [{lo:g}, {hi:g}]")
        self.steps_per_leg = int(steps_per_leg)
        self.max_load = float(max_load)
        self.pickup_probability = float(pickup_probability)
        self.drop_probability = float(drop_probability)
        self.jump_radius = float(jump_radius)
        self.first_target_radius = float(first_target_radius)
        self.start_radius = float(start_radius)
        """Radius of the ball around the first target the vehicle starts in (1 m: the waypoint task's)."""
        if self.first_target_radius > 0.0:
            # Three more uniforms for the first target; without it the stream is the one before.
            self.spawn_draws = type(self).spawn_draws + 3

    @property
    def max_steps(self) -> int:
        return self.LEGS * self.steps_per_leg

    def allocate(self, n: int) -> None:
        self.targets = np.zeros((n, self.LEGS, 3))
        self.load_factor = np.ones(n)
        """``(N,)`` the mass factor of each vehicle's load this episode (1: no load)."""
        self.drops = np.zeros(n, dtype=bool)
        self.empty_mass = np.zeros(n)
        self.empty_hub = np.zeros(n)

    spawn_draws = 6 + 9  # the waypoint task's start, then 2 targets, load, pick-up and drop coins (+ 3: the first target)

    def spawn(self, u):
        # The schedule's uniforms wait here for on_reset, which the core calls next for the same vehicles.
        self._pending = u[:, 6:]
        # The first target's three uniforms, where drawn, follow the class's own (the stream before
        # them is unchanged); it lies within 1 m of the origin and the start within 1 m of it, so no
        # start leaves the 2 m box.
        extra = type(self).spawn_draws
        first = uniform_in_ball(u[:, extra:extra + 3], self.first_target_radius) if self.first_target_radius > 0.0 else 0.0
        self._pending_first = first
        return first + uniform_in_ball(u[:, :3], self.start_radius), spawn_attitude(u[:, 3:6])

    def on_reset(self, core: QuadrotorCore, index) -> None:
        u = self._pending
        self.targets[index, 0] = self._pending_first
        self.targets[index, 1] = self._next_target(self.targets[index, 0], u[:, 0:3])
        self.targets[index, 2] = self._next_target(self.targets[index, 1], u[:, 3:6])
        picks = u[:, 7] < self.pickup_probability
        self.load_factor[index] = np.where(picks, 1.0 + self.max_load * u[:, 6], 1.0)
        self.drops[index] = picks & (u[:, 8] < self.drop_probability)
        self.empty_mass[index] = core.vehicles.m[index]
        self.empty_hub[index] = core.vehicles.r[index]
        core.target_position[index] = self.targets[index, 0]
        core.target_yaw[index] = 0.0

    def _next_target(self, previous: np.ndarray, u: np.ndarray) -> np.ndarray:
        """A jump of at most ``jump_radius`` from ``previous``, kept in the ``TARGET_RADIUS_M`` ball
        (projecting onto the ball moves no point farther from one inside it)."""
        target = previous + uniform_in_ball(u, self.jump_radius)
        norm = np.linalg.norm(target, axis=1, keepdims=True)
        return target * np.minimum(1.0, self.TARGET_RADIUS_M / np.maximum(norm, 1e-12))

    def after_step(self, core: QuadrotorCore, crashed):
        leg_starts = (core.steps % self.steps_per_leg == 0) & (core.steps < self.max_steps) & ~crashed
        second = np.flatnonzero(leg_starts & (core.steps == self.steps_per_leg))
        third = np.flatnonzero(leg_starts & (core.steps == 2 * self.steps_per_leg))
        if second.size:
            core.target_position[second] = self.targets[second, 1]
            loaded = second[self.load_factor[second] > 1.0]
            if loaded.size:
                core.vehicles.update(loaded, m=self.load_factor[loaded] * self.empty_mass[loaded],
                                     r=self.empty_hub[loaded] + self.HUB_EXTRA_M, check_hover=False)
        if third.size:
            core.target_position[third] = self.targets[third, 2]
            dropped = third[self.drops[third]]
            if dropped.size:
                core.vehicles.update(dropped, m=self.empty_mass[dropped], r=self.empty_hub[dropped])
        return np.zeros(core.n, dtype=bool), core.steps >= self.max_steps

    def observe(self, obs):
        return clip_target_error(obs, self.OBSERVED_ERROR_MAX_M)

    def info(self, core: QuadrotorCore) -> dict[str, np.ndarray]:
        return {"load_factor": self.load_factor.copy()}

    def succeeded(self, core: QuadrotorCore, terminated, truncated):
        """Still in the box, upright and finite at the time limit (as the waypoint task)."""
        return np.asarray(truncated) & ~np.asarray(terminated)

    def loaded_mass(self, core: QuadrotorCore):
        return self.empty_mass * self.load_factor
