"""Gymnasium environments: each task as a single-vehicle ``Env`` and a natively vectorized
``VectorEnv`` (one batched simulator call per step, NEXT_STEP autoreset), both thin shells
around :class:`~quadrl.envs.core.QuadrotorCore`.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from quadrl.envs.core import CoreConfig, Failure, QuadrotorCore
from quadrl.envs.observation import OBS_SIZE
from quadrl.envs.tasks import TASKS, Phase

OBSERVATION_SPACE = spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (4,), np.float32)


def _scalar_info(core: QuadrotorCore, i: int) -> dict[str, Any]:
    """Vehicle ``i``'s info as plain Python values, failure and phase as readable labels."""
    info: dict[str, Any] = {}
    for key, value in core.info().items():
        v = value[i]
        if key == "failure":
            info[key] = Failure(int(v)).label
        elif key == "phase":
            info[key] = Phase(int(v)).label
        elif np.ndim(v) == 0:
            v = v.item()
            info[key] = None if isinstance(v, float) and np.isnan(v) else v  # NaN: not defined yet
        else:
            info[key] = np.array(v)
    info["vehicle"] = core.vehicles.as_dict(i)
    return info


class QuadrotorEnv(gymnasium.Env):
    """One vehicle flying a task (the core with ``N = 1``). Subclasses document the task."""

    metadata = {"render_modes": ["rgb_array"]}
    observation_space = OBSERVATION_SPACE
    action_space = ACTION_SPACE

    def __init__(self, task, config: CoreConfig, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r} must be None or one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.core = QuadrotorCore(task, 1, config)
        self.metadata = {**self.metadata, "render_fps": config.control_hz}
        self._renderer = None

    def render(self):
        """``rgb_array``: the vehicle, its trail and the waypoints as an ``(H, W, 3)`` uint8 array
        (see :mod:`quadrl.envs.render`); None without a render mode."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from quadrl.envs.render import FlightRenderer  # matplotlib only when rendering

            self._renderer = FlightRenderer(self.core, 0)
        return self._renderer.frame()

    def close(self):
        self._renderer = None
        super().close()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None or self.core.episode_rngs[0] is None:
            self._np_random_seed = self.core.seed(0, seed)
            self._np_random = self.core.episode_rngs[0]
        self.core.reset(np.array([0]), options)
        return self.core.observe()[0], _scalar_info(self.core, 0)

    def step(self, action):
        try:
            action = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action must be 4 numbers (normalized motor speeds in [-1, 1]), got {action!r:.80}") from None
        if action.shape != (4,):
            raise ValueError(f"action must have shape (4,) (normalized motor speeds in [-1, 1]), got {action.shape}")
        reward, terminated, truncated = self.core.step(action[None])
        info = _scalar_info(self.core, 0)
        info["is_success"] = bool(self.core.task.succeeded(self.core, terminated, truncated)[0])
        return self.core.observe()[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info


class QuadrotorVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` vehicles flying a task in one batched simulator call per step.

    Autoreset is NEXT_STEP: the step after an episode ends resets that vehicle (its action is
    ignored; reward 0, not terminated, not truncated); with ``AutoresetMode.DISABLED`` an ended
    vehicle coasts on until ``reset``. ``reset(seed=s)`` seeds vehicle ``i`` with
    ``s + i`` (as Gymnasium's ``SyncVectorEnv``), so vehicle ``i`` flies exactly what the single
    environment flies after ``reset(seed=s + i)``. ``info`` holds one array per key, all
    vehicles, with ``failure`` as :class:`~quadrl.envs.core.Failure` codes.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, task, config: CoreConfig, num_envs: int, autoreset_mode: AutoresetMode = AutoresetMode.NEXT_STEP):
        if isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} must be an integer >= 1")
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"autoreset_mode = {autoreset_mode!r} must be AutoresetMode.NEXT_STEP or AutoresetMode.DISABLED")
        self.autoreset = autoreset_mode is AutoresetMode.NEXT_STEP
        self.num_envs = int(num_envs)
        self.core = QuadrotorCore(task, self.num_envs, config)
        self.single_observation_space = OBSERVATION_SPACE
        self.single_action_space = ACTION_SPACE
        self.observation_space = batch_space(OBSERVATION_SPACE, self.num_envs)
        self.action_space = batch_space(ACTION_SPACE, self.num_envs)
        self.metadata = {**self.metadata, "render_fps": config.control_hz, "autoreset_mode": autoreset_mode}
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or a list of {self.num_envs} ints, got {len(seeds)}")
            for i, s in enumerate(seeds):
                self.core.seed(i, s)
        if options is None:
            self._reset_vehicles(np.arange(self.num_envs))
        else:
            self.core.reset(np.arange(self.num_envs), options)
        self._needs_reset[:] = False
        return self.core.observe(), self._info(np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool))

    def step(self, actions):
        try:
            actions = np.array(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numbers of shape ({self.num_envs}, 4), got {actions!r:.80}") from None
        if actions.shape != (self.num_envs, 4):
            raise ValueError(f"actions must have shape ({self.num_envs}, 4), got {actions.shape}")
        resetting = np.flatnonzero(self._needs_reset)
        actions[resetting] = 0.0  # ignored: those vehicles start a new episode
        reward, terminated, truncated = self.core.step(actions)
        if resetting.size and self.autoreset:
            self._reset_vehicles(resetting)
            reward[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
        if self.autoreset:
            self._needs_reset = terminated | truncated
        return self.core.observe(), reward, terminated, truncated, self._info(terminated, truncated)

    def _reset_vehicles(self, index: np.ndarray) -> None:
        """Start new episodes for the vehicles at ``index`` (the autoreset, and ``reset`` without
        options); a training environment that draws each episode's conditions overrides it."""
        self.core.reset(index)

    def _info(self, terminated, truncated) -> dict[str, np.ndarray]:
        info = self.core.info()
        info["is_success"] = self.core.task.succeeded(self.core, terminated, truncated)
        return info


_WAYPOINT_DOC = """Waypoint guidance [paper 4.1; SPEC 3-4]: fly to the origin with yaw 0.

    Construct with ``gymnasium.make("quadrl/Waypoint-v0", mode="train", vehicles=None,
    disturbances=False, control_hz=None)``.

    **Modes.** ``train``: 20 Hz, 1200 steps (60 s), vehicles from the ``training`` set.
    ``experiment``: 40 Hz, 500 steps (12.5 s), vehicles from ``waypoint-experiment``.
    ``vehicles`` overrides the set (``training``, ``fixed``, ``waypoint-experiment``,
    ``payload-experiment``, and the agile ``agile``, ``agile-waypoint``, ``agile-payload`` of
    SPEC 10). ``control_hz`` overrides the rate (default: the mode's; 100 Hz for experiments on
    an agile set); the time limit stays 60 s or 12.5 s. ``disturbances``: ``True`` adds the
    paper's Gaussian sensor noise (std 0.05 on every observation component) and motor-delay
    filter ``0.5 new + 0.5 previous``; a mapping composes SPEC 10's effects, e.g. ``{"noise":
    0.1, "latency": 2, "wind": {"mean": [0.1, 0, 0], "gust": 0.05}}`` (see
    :mod:`quadrl.envs.effects` for every effect, its unit and default).

    **Observation** (12 float32, unbounded):

    =====  ========  ======  ==============================================
    index  name      unit    meaning
    =====  ========  ======  ==============================================
    0-2    e_x..e_z  m       position minus target, world axes (z up)
    3      e_psi     rad     yaw minus target yaw, wrapped to [-pi, pi)
    4, 5   phi,      rad     roll, pitch (ZYX Euler)
           theta
    6-8    u, v, w   m/s     body-frame velocity (x forward, y left, z up)
    9-11   p, q, r   rad/s   body angular rates
    =====  ========  ======  ==============================================

    **Action** (4 float32 in [-1, 1]): normalized motor speeds, ``Omega_i = 5323 (1 + a_i)``
    RPM; motor 1 on +y (left), 2 on -x (rear), 3 on -y (right), 4 on +x (front), the layout
    of SPEC 1's torques and allocation matrix. Out-of-range values are clipped (motor
    saturation); NaN or a wrong shape raises ``ValueError``.

    **Reward**: ``-1.0 |e_pos| - 0.1 |(phi, theta)| - 0.5 |e_psi|`` after each step, or -80 on
    the step that terminates.

    **Start**: uniform in the 1 m ball around the target, at rest; roll and pitch
    U[-0.064 pi, 0.064 pi], yaw U[-0.3 pi, 0.3 pi].

    **Termination** (a failure): leaving the box |x|, |y|, |z| <= 2 m, or tilting past 90
    degrees, or a state that is no longer finite (``non_finite``). **Truncation**: the time limit
    (success in the experiment: ``info["is_success"]``).

    **reset options**: ``{"vehicle": {"d": in, "r": m, "L": m, "m": kg[, "f": motor share on an
    agile set]}, "position": [x, y, z], "euler": [roll, pitch, yaw], "disturbances": {effect:
    severity}, "allow_outside_envelope": False}``, each key (and each vehicle field) optional; the
    rest is drawn as usual. Vehicles outside the model's envelope
    (:data:`quadrl.sim.vehicle.ENVELOPE`) are refused unless allowed. Disturbance severities given
    here hold until changed (in the vector env: per vehicle, ``(num_envs,)`` arrays). ``info`` has
    ``failure`` (None, "out_of_bounds", "tilt", "non_finite"), ``time`` (s), ``mass``, ``target``
    and ``vehicle``.

    **Version history**: v0, the paper's task as fixed by SPEC.md; SPEC 10's effects, agile sets
    and ``control_hz`` are off or at the paper's values unless asked for.
    """

_PAYLOAD_DOC = """Payload pick-up and drop course [paper 4.2; SPEC 4], 40 Hz.

    Construct with ``gymnasium.make("quadrl/PayloadCourse-v0", vehicles="payload-experiment",
    disturbances=True, control_hz=None, steps_per_leg=None)`` (``steps_per_leg`` default: 12.5 s
    at the control rate; agile sets fly at 100 Hz). ``disturbances`` as the waypoint task, plus
    the ``payload`` effect (pick-up mass factor ``1 + p``, paper 0.3).

    Spawn uniform in the 0.5 m cube around the pick-up point P = (-0.8, -0.3, -0.5) m, attitude
    as in the waypoint task. Targets in order: P, the drop point D = (0.8, 0.3, 0.5) m, then P.
    A target is reached when ``|e_pos| <= 0.15 m`` and the vehicle is steady at that step (RMS of
    roll, pitch and yaw error <= 0.15 rad; RMS of p, q, r <= 0.15 rad/s). On reaching P the
    payload is picked up (mass x 1.3, hub radius + 0.1 m, inertia recomputed); at D it is
    released.

    **Observation and action**: as ``quadrl/Waypoint-v0``, except that the observed target error
    ``(e_x, e_y, e_z)`` is scaled to 1 m where it is longer. Disturbances (sensor noise, motor
    delay) are on by default.

    **Reward**: as the waypoint task, on the current target (unclipped error); -80 on a failing
    termination.

    **Termination**: success on reaching the final P (``info["is_success"]``), or failure by
    leaving the box, tilting past 90 degrees or a non-finite state. **Truncation**: 500 steps (12.5 s) since spawn or
    the last waypoint without reaching the next one (``info["failure"] == "timeout"``).

    ``info``: ``phase`` ("to_pickup", "to_drop", "to_return", "done"), ``waypoints_reached``
    (0-3), ``completion_time`` (s from spawn to the final P; None before, NaN in the vector
    env), ``failure``, ``time``,
    ``mass``, ``target``, ``vehicle``. ``reset`` options as the waypoint task.

    **Version history**: v0, the paper's course as fixed by SPEC.md.
    """


class WaypointEnv(QuadrotorEnv):
    __doc__ = _WAYPOINT_DOC

    def __init__(self, mode: str = "train", vehicles: str | None = None, disturbances=None, control_hz: float | None = None,
                 render_mode: str | None = None):
        super().__init__(*TASKS["waypoint"].setup(mode, vehicles, disturbances, control_hz), render_mode=render_mode)


class WaypointVectorEnv(QuadrotorVectorEnv):
    __doc__ = _WAYPOINT_DOC

    def __init__(self, num_envs: int = 1, mode: str = "train", vehicles: str | None = None, disturbances=None,
                 control_hz: float | None = None):
        super().__init__(*TASKS["waypoint"].setup(mode, vehicles, disturbances, control_hz), num_envs)


class PayloadCourseEnv(QuadrotorEnv):
    __doc__ = _PAYLOAD_DOC

    def __init__(self, vehicles: str | None = None, disturbances=None, steps_per_leg: int | None = None,
                 control_hz: float | None = None, render_mode: str | None = None):
        super().__init__(*TASKS["payload"].setup("experiment", vehicles, disturbances, control_hz, steps_per_leg),
                         render_mode=render_mode)


class PayloadCourseVectorEnv(QuadrotorVectorEnv):
    __doc__ = _PAYLOAD_DOC

    def __init__(self, num_envs: int = 1, vehicles: str | None = None, disturbances=None, steps_per_leg: int | None = None,
                 control_hz: float | None = None):
        super().__init__(*TASKS["payload"].setup("experiment", vehicles, disturbances, control_hz, steps_per_leg), num_envs)


ENV_CLASSES = {
    "waypoint": (WaypointEnv, WaypointVectorEnv),
    "payload": (PayloadCourseEnv, PayloadCourseVectorEnv),
}
"""The single and vector environment class of each task in :data:`quadrl.envs.tasks.TASKS`."""


def make_vector_env(task: str, n: int, *, mode: str = "experiment", vehicles: str | None = None, disturbances=None,
                    control_hz: float | None = None, autoreset: bool = True):
    """A vector environment of ``n`` vehicles for a task of the registry. ``autoreset=False``
    (Gymnasium's ``AutoresetMode.DISABLED``): a vehicle whose episode ended coasts on, unreset,
    until the caller resets it; the experiment protocol flies each vehicle once and so saves the
    resets."""
    spec = TASKS[task]
    mode_ = AutoresetMode.NEXT_STEP if autoreset else AutoresetMode.DISABLED
    return QuadrotorVectorEnv(*spec.setup(mode, vehicles, disturbances, control_hz), n, mode_)
