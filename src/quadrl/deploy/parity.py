"""Inputs to check an export against the PyTorch controller it came from: observations that are
random, at the edges (zeros, +-1e3, one component at a time), and recorded from real flights of
the payload course (:func:`record_flights`, through the protocol's own :func:`fly_batch`, with the
position integral the controller kept at each step), and sequences that drive the position
integral through its radius and into its clip (:func:`offset_sequences`).

The adaptive controller's window needs one more tool. Its network reads its own last actions, so
a replay feeds each export's 1e-7 rounding differences back into the next input; over a flight
of several hundred steps flown open loop (the observations recorded, not flown again) they can
grow to 1e-1 (measured on the shipped policy: below 1e-5 for 130 steps, 5e-2 at step 400).
:func:`shadow_window` therefore checks one step at a time: the Python inputs adopt the export's
window after every step, so each step is compared from the same state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadrl.controllers.base import Controller, Targets
from quadrl.deploy.policy import OBS_SIZE
from quadrl.envs.observation import E_POS
from quadrl.eval.protocol import EvaluationConfig, fly_batch
from quadrl.policy.history import ACT_WIDTH, OBS_WIDTH
from quadrl.policy.inputs import ActorInputs
from quadrl.policy.integral import POSITION_INTEGRAL_RADIUS_M

EDGE = 1e3
"""Magnitude of the edge observations (far beyond any flight: the exports must agree there too)."""


@dataclass
class Flights:
    """What a controller saw and did, step by step, for ``N`` vehicles flown together."""

    obs: np.ndarray
    """``(T, N, 12)`` float32 observations, as the controller received them."""
    target_yaw: np.ndarray
    """``(T, N)`` target yaw (rad)."""
    actions: np.ndarray
    """``(T, N, 4)`` the controller's motor actions."""
    rows: list[dict]
    """The protocol's per-test rows."""
    integral: np.ndarray | None = None
    """``(T, N, 3)`` float64: the controller's position integral after each step (None for a
    controller without one)."""


class _Recorder:
    def __init__(self, inner: Controller):
        self.inner, self.name = inner, inner.name
        self.obs, self.yaw, self.actions, self.integral = [], [], [], []

    def reset(self, n: int, dt: float) -> None:
        self.inner.reset(n, dt)

    def act(self, obs: np.ndarray, targets: Targets) -> np.ndarray:
        action = self.inner.act(obs, targets)
        self.obs.append(np.array(obs, dtype=np.float32))
        self.yaw.append(np.array(targets.yaw, dtype=np.float64))
        self.actions.append(np.array(action, dtype=np.float32))
        integral = getattr(self.inner, "integral", None)  # LearnedController's PositionIntegral
        if integral is not None and hasattr(integral, "value"):
            self.integral.append(integral.value.copy())
        return action


def record_flights(controller: Controller, tests: int = 8, seed: int = 0, task: str = "payload",
                   disturbances=None) -> Flights:
    """Fly tests ``0 .. tests - 1`` of the payload course (with the paper's disturbances; or
    ``task`` with ``disturbances``, as :class:`~quadrl.eval.protocol.EvaluationConfig`) and record
    every step (vehicles whose flight ended keep being stepped with a zero observation, as in
    :func:`fly_batch`)."""
    recorder = _Recorder(controller)
    config = EvaluationConfig(task=task, disturbances=disturbances, successes=tests, max_tests=tests, seed=seed)
    rows, _ = fly_batch(recorder, config, 0, tests)
    integral = np.stack(recorder.integral) if recorder.integral else None
    return Flights(np.stack(recorder.obs), np.stack(recorder.yaw), np.stack(recorder.actions), rows, integral)


def synthetic_observations(n: int, seed: int = 0) -> np.ndarray:
    """``n`` float32 observations ``(n, 12)``: about 40% in the flight range, 20% wide, 20% uniform
    in +-1e3, 20% edges (zeros, all +-1e3, one component +-1e3 or +-1 with the rest 0, tiny
    values, random signs times 1e3)."""
    rng = np.random.default_rng([seed, 1])
    scale = np.array([0.5, 0.5, 0.5, np.pi / 2, 0.3, 0.3, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    n_flight, n_wide, n_uniform = int(0.4 * n), int(0.2 * n), int(0.2 * n)
    edges = [np.zeros((10, OBS_SIZE)), np.full((5, OBS_SIZE), EDGE), np.full((5, OBS_SIZE), -EDGE),
             np.full((5, OBS_SIZE), 1e-30), np.full((5, OBS_SIZE), -1e-30)]
    for value in (EDGE, -EDGE, 1.0, -1.0):
        edges.append(value * np.eye(OBS_SIZE))
    fixed = np.concatenate(edges)
    n_signs = n - n_flight - n_wide - n_uniform - len(fixed)
    if n_signs < 0:
        raise ValueError(f"n = {n} is too small for the {len(fixed)} fixed edge observations")
    parts = [
        rng.normal(0.0, 1.0, (n_flight, OBS_SIZE)) * scale,
        rng.normal(0.0, 10.0, (n_wide, OBS_SIZE)),
        rng.uniform(-EDGE, EDGE, (n_uniform, OBS_SIZE)),
        fixed,
        EDGE * rng.choice([-1.0, 1.0], (n_signs, OBS_SIZE)) * rng.uniform(0.0, 1.0, (n_signs, 1)),
    ]
    return np.concatenate(parts).astype(np.float32)


def observation_set(flights: Flights, n: int = 10_000, recorded: int = 4000, seed: int = 0) -> np.ndarray:
    """``n`` observations: the first ``recorded`` steps of ``flights`` (all vehicles of each
    step), then :func:`synthetic_observations` for the rest."""
    flown = flights.obs.reshape(-1, OBS_SIZE)[:recorded]
    if len(flown) < recorded:
        raise ValueError(f"the flights recorded {len(flown)} observations; {recorded} were asked for")
    return np.concatenate([flown, synthetic_observations(n - recorded, seed)])


def offset_sequences(steps: int = 600, n: int = 64, seed: int = 0) -> np.ndarray:
    """``(steps, n, 12)`` float32 observations of flight size whose position error holds a
    per-vehicle offset (norms from 0 to 1.5 times the integral's radius) plus a little noise, and
    for a quarter of the vehicles swings in and out of the radius. With the defaults, at 40 Hz:
    the integral of 42 of the 64 vehicles reaches its limit in some axis, 12 never integrate
    (always outside the radius) and the condition switches for 18."""
    rng = np.random.default_rng([seed, 2])
    scale = np.array([0.5, 0.5, 0.5, np.pi / 2, 0.3, 0.3, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    obs = rng.normal(0.0, 1.0, (steps, n, OBS_SIZE)) * scale
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    offset = direction * np.linspace(0.0, 1.5 * POSITION_INTEGRAL_RADIUS_M, n)[:, None]
    e = offset[None] + rng.normal(0.0, 0.01, (steps, n, 3))
    swing = np.arange(n) % 4 == 3
    t = np.arange(steps)[:, None, None]
    e[:, swing] *= 1.0 + 0.8 * np.sin(2.0 * np.pi * t / 97.0)  # in and out of the radius
    obs[..., E_POS] = e
    return obs.astype(np.float32)


def replay(controller: Controller, obs_steps: np.ndarray, dt: float, yaw_steps: np.ndarray | None = None,
           integral=None) -> tuple[np.ndarray, np.ndarray | None]:
    """Fly ``controller`` from a reset over recorded observations ``(T, N, 12)`` (target at the
    origin; yaw ``(T, N)`` or 0): its actions ``(T, N, 4)`` and, where ``integral(controller)``
    is given, the position integral ``(T, N, 3)`` after each step (else None)."""
    n = obs_steps.shape[1]
    controller.reset(n, dt)
    actions, integrals = [], []
    for t, obs in enumerate(obs_steps):
        yaw = np.zeros(n) if yaw_steps is None else np.asarray(yaw_steps[t], np.float64)
        actions.append(controller.act(obs, Targets(np.zeros((n, 3)), yaw, np.zeros(n, bool))))
        if integral is not None:
            integrals.append(np.array(integral(controller), dtype=np.float64))
    return np.stack(actions), (np.stack(integrals) if integrals else None)


def window_state(inputs: ActorInputs) -> np.ndarray:
    """The window of ``inputs`` in the exports' layout ``(N, 16 K + 1)`` float32 (the ONNX
    ``window`` state, C's ``quadrl_policy_window``): observations, actions, the started flag."""
    window = inputs.window
    started = np.full((inputs.n, 1), 1.0 if inputs.started else 0.0, np.float32)
    return np.concatenate([window.observations.reshape(inputs.n, -1), window.actions.reshape(inputs.n, -1), started], axis=1)


def adopt_window(inputs: ActorInputs, state: np.ndarray) -> None:
    """Set the window of ``inputs`` (after a step) to an export's ``state`` ``(N, 16 K + 1)``."""
    window = inputs.window
    k, n = window.history, inputs.n
    state = np.asarray(state, np.float32)
    window.observations[:] = state[:, : k * OBS_WIDTH].reshape(n, k, OBS_WIDTH)
    window.actions[:] = state[:, k * OBS_WIDTH : k * (OBS_WIDTH + ACT_WIDTH)].reshape(n, k, ACT_WIDTH)


def shadow_window(reference, obs_steps: np.ndarray, dt: float, export_step) -> dict:
    """Fly an adaptive export and its Python controller ``reference`` (a
    :class:`~quadrl.controllers.learned.LearnedController`: its actor, window, integral and the
    integral's settings) side by side over ``obs_steps`` ``(T, N, 12)`` from a reset, the Python
    side adopting the export's window after every step. ``export_step(obs)`` is one step of the
    export from its own state: ``(action (N, 4), window after the step (N, 16 K + 1))``, and where
    the reference flies a motor allocation, its state after the step ``(N, 8)`` third: the Python
    allocation then re-scales the Python action from the export's state of the step before.

    Returns the largest action difference, the largest difference of the window's actions, and
    whether the window's observations and started flags were the same bits at every step."""
    n = obs_steps.shape[1]
    reference.reset(n, dt)
    inputs, allocation = reference.inputs, reference.allocation
    worst_action = worst_window_action = 0.0
    same_observations = True
    split = reference.history * OBS_WIDTH
    for obs in obs_steps:
        obs64 = np.asarray(obs, np.float64)
        expected = reference.actions(inputs.rows(obs64))
        inputs.acted(expected)
        got, window, *allocated = export_step(obs)
        if allocation is not None:
            expected = allocation.allocate(expected, obs64)
            allocation.adopt(allocated[0])
        mine = window_state(inputs)
        worst_action = max(worst_action, float(np.abs(got - expected).max()))
        worst_window_action = max(worst_window_action, float(np.abs(window[:, split:-1] - mine[:, split:-1]).max()))
        same_observations &= bool(np.array_equal(window[:, :split], mine[:, :split]) and np.array_equal(window[:, -1], mine[:, -1]))
        adopt_window(inputs, window)
    return {"action": worst_action, "window_action": worst_window_action, "same_observations": same_observations}


def lockstep_allocation(settings, obs_steps: np.ndarray, dt: float, allocated_step, plain_step) -> dict:
    """Fly an export with the motor allocation and the same export without it
    (``allocation=False``, or C built with ``-DQUADRL_POLICY_NO_ALLOCATION``) side by side over
    ``obs_steps`` ``(T, N, 12)`` from a reset, and a Python
    :class:`~quadrl.policy.allocation.MotorAllocation` (``settings``) on the plain export's
    actions, which are the allocated export's network actions to the bit (the allocation sits
    after everything the network reads). ``allocated_step(obs)`` gives ``(action (N, 4), allocation
    state after the step (N, 8))``, ``plain_step(obs)`` the action.

    Returns whether the actions sent and the state were the Python ones bit for bit at every step,
    the first step where they were not (None), and how far the estimates moved from 1."""
    from quadrl.policy.allocation import MotorAllocation

    n = obs_steps.shape[1]
    python = MotorAllocation(n, dt, settings)
    moved = 0.0
    for t, obs in enumerate(obs_steps):
        sent, state = allocated_step(obs)
        expected = python.allocate(plain_step(obs), np.asarray(obs, np.float64))
        if not (np.array_equal(sent, expected) and np.array_equal(state, python.state())):
            return {"same": False, "first_difference": t, "moved": moved}
        moved = max(moved, float(np.abs(python.estimate - 1.0).max()))
    return {"same": True, "first_difference": None, "moved": moved}


def c_window_step(policy):
    """:func:`shadow_window`'s ``export_step`` for a compiled export (a
    :class:`~quadrl.deploy.c_export.CPolicy` after its reset): the action, the window and, where
    the export carries one, the motor allocation's state."""
    def step(obs):
        action = policy.act(obs)
        return (action, policy.window(), *([policy.allocation()] if policy.carries_allocation else []))
    return step


def onnx_window_step(controller):
    """:func:`shadow_window`'s ``export_step`` for an ONNX export (an
    :class:`~quadrl.deploy.onnx_export.OnnxController` after its reset), its state fed back."""
    def step(obs):
        action = controller.act(obs, None)
        return (action, controller.window, *([controller.allocation] if controller.carries_allocation else []))
    return step
