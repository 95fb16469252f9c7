"""The experiment protocol of SPEC.md section 8: test freshly sampled vehicles until a target
number of successes, all vehicles of a batch flown in parallel, one row per test.

Test ``k`` of a run with seed ``s`` is seeded from ``(s, k)`` alone, and the run stops at the
test that brings the target-th success, so the result does not depend on the batch size.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np
from tqdm.auto import tqdm

from quadrl.controllers.base import Controller, Targets
from quadrl.envs.core import Failure, QuadrotorCore
from quadrl.envs.effects import describe, parse_disturbances
from quadrl.envs.flight import FlightStep, fly_once
from quadrl.envs.gym_envs import make_vector_env as _make_task_env
from quadrl.envs.observation import E_POS
from quadrl.envs.tasks import TASKS as TASK_REGISTRY
from quadrl.envs.tasks import Phase
from quadrl.eval.metrics import PRECISE_ERROR_M, final_error, final_errors, mean_ci95, mean_std, settling_time
from quadrl.sim import state as st

TASKS = tuple(TASK_REGISTRY)
COURSE_LEGS = tuple(phase.label for phase in Phase if phase is not Phase.DONE)
"""The payload course's legs, in order (``to_pickup``: spawn to P, ``to_drop``: P to D with the
payload, ``to_return``: D to P): each test's row gives ``LEG_s``, the leg's duration."""


@dataclass(frozen=True)
class EvaluationConfig:
    """One experiment: a task, its disturbances and the protocol's budget."""

    task: str = "waypoint"
    """``waypoint`` (the waypoint experiment, 40 Hz, 500 steps) or ``payload`` (the course)."""
    disturbances: Any = None
    """True (the paper's sensor noise and motor delay), False, a mapping of SPEC 10 effects to
    severities, or None: the paper's choice (off for waypoint, on for payload)."""
    successes: int = 100
    """Stop after this many successes [paper 5]."""
    max_tests: int = 1000
    """... or after this many tests, whichever comes first [chosen]."""
    batch_size: int = 128
    """Vehicles flown in parallel (does not change the result)."""
    seed: int = 0
    vehicles: str | None = None
    """Vehicle set; None: the task's experiment set (SPEC 2)."""
    record_trajectories: bool = False
    control_hz: float | None = None
    """Control rate (Hz); None: the vehicle set's (agile: 100) or the task's (40) [SPEC 10]."""

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(f"task = {self.task!r} is unknown; choose one of {TASKS}")
        for name, lo in (("successes", 1), ("max_tests", 1), ("batch_size", 1)):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < lo:
                raise ValueError(f"{name} = {value!r} must be an integer >= {lo}")
        if isinstance(self.seed, (bool, np.bool_)) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed = {self.seed!r} must be a non-negative integer")
        # Refuse a bad vehicle set, rate or disturbance mapping now, not after the first batch.
        TASK_REGISTRY[self.task].setup("experiment", self.vehicles, self.disturbance_spec, self.control_hz)
        parse_disturbances(self.disturbance_spec, 1)

    @property
    def disturbance_spec(self):
        """What the environment gets: the task's default where ``disturbances`` is None."""
        if self.disturbances is None:
            return TASK_REGISTRY[self.task].mode("experiment").disturbances
        return self.disturbances

    @property
    def with_disturbances(self) -> bool:
        return bool(parse_disturbances(self.disturbance_spec, 1))

    @property
    def rate_hz(self) -> float:
        """The control rate this experiment flies at (Hz)."""
        return TASK_REGISTRY[self.task].setup("experiment", self.vehicles, self.disturbance_spec, self.control_hz)[1].control_hz

    @property
    def vehicle_set(self) -> str:
        return self.vehicles or TASK_REGISTRY[self.task].mode("experiment").vehicles


@dataclass
class EvaluationResult:
    controller: str
    config: EvaluationConfig
    rows: list[dict]
    summary: dict
    trajectories: list[dict] = field(default_factory=list)


def test_seed(seed: int, k: int) -> int:
    """Seed of test ``k`` of a run seeded ``seed``."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1, np.uint64)[0] >> 1)


def make_vector_env(config: EvaluationConfig, n: int, autoreset: bool = True):
    return _make_task_env(config.task, n, vehicles=config.vehicles, disturbances=config.disturbance_spec,
                          control_hz=config.control_hz, autoreset=autoreset)


def fly_batch(controller: Controller, config: EvaluationConfig, first_test: int, n: int,
              on_step: Callable[[QuadrotorCore, np.ndarray], None] | None = None, *,
              tests: list[int] | None = None, options: dict | None = None) -> tuple[list[dict], list[dict]]:
    """Fly tests ``first_test .. first_test + n - 1`` together; one row (and, when asked, one
    trajectory) per test. ``on_step(core, ended)`` is called after the reset and after every
    step, ``ended`` marking the vehicles whose flight ended at that step (the core still holds
    their final state: the autoreset comes with the next step).

    ``tests`` flies those test numbers instead (repeats allowed: the robustness suite flies the
    same tests at several severities), and ``options`` are the batch's reset options (per-vehicle
    disturbance severities)."""
    numbers = list(range(first_test, first_test + n)) if tests is None else [int(t) for t in tests]
    n = len(numbers)
    # Each vehicle flies once: a finished one coasts unreset (its result is already taken), so
    # the batch pays no resets, and the batch's other flights are the same (vehicles and
    # controllers act row by row).
    env = make_vector_env(config, n, autoreset=False)
    core = env.core
    seeds = [test_seed(config.seed, t) for t in numbers]
    vehicles: list[dict] = []
    # What each step must keep: the waypoint metrics need speeds and errors, trajectories all
    # four; the payload course's outcome needs none.
    spec = TASK_REGISTRY[config.task]
    settles = "settling_time" in spec.metrics
    course = "completion_time" in spec.metrics
    keep_metrics = settles or config.record_trajectories
    positions, eulers, speeds, errors, true_errors, actions = [], [], [], [], [], []
    outcome = {
        "success": np.zeros(n, bool), "failure": np.zeros(n, np.int8),
        "waypoints_reached": np.zeros(n, np.int64), "completion_time": np.full(n, np.nan),
        "end_error": np.full(n, np.nan),
        "reached_step": np.full((n, len(COURSE_LEGS)), -1, np.int64),  # step at which waypoint k was reached
    }
    previous_target = np.full((n, 3), np.nan)

    def act(obs: np.ndarray, info: dict) -> np.ndarray:
        nonlocal previous_target
        target = info["target"]
        changed = np.any(target != previous_target, axis=1)
        previous_target = target
        action = controller.act(obs, Targets(target, core.target_yaw.copy(), changed))
        if config.record_trajectories:
            actions.append(np.asarray(action, dtype=np.float32).copy())
        return action

    def record(flight: FlightStep) -> None:
        state = core.sim.state
        if flight.step == 0:  # the vehicles as drawn (the payload course changes them in flight)
            vehicles.extend(core.vehicles.as_dict(i) for i in range(n))
        if keep_metrics:
            speeds.append(np.linalg.norm(state[:, st.VEL], axis=1))
            errors.append(core.measurement.obs[:, E_POS].copy())
        if settles:  # the true distance to the target (the measured error carries the sensor noise)
            true_errors.append(np.linalg.norm(core.target_position - state[:, st.POS], axis=1))
        if config.record_trajectories:
            positions.append(state[:, st.POS].copy())
            eulers.append(st.quaternion_to_euler(state[:, st.QUAT]))
        done, info = flight.ended, flight.info
        if course and "waypoints_reached" in info:  # where the course's time goes, leg by leg
            reached = outcome["reached_step"]
            for k in range(len(COURSE_LEGS)):
                reached[(info["waypoints_reached"] > k) & (reached[:, k] < 0), k] = flight.step
        if on_step is not None:
            on_step(core, done)
        if not done.any():
            return
        outcome["success"][done] = info["is_success"][done]
        outcome["failure"][done] = info["failure"][done]
        outcome["end_error"][done] = np.linalg.norm(core.target_position[done] - state[done][:, st.POS], axis=1)
        if "waypoints_reached" in info:
            outcome["waypoints_reached"][done] = info["waypoints_reached"][done]
            outcome["completion_time"][done] = info["completion_time"][done]

    controller.reset(n, core.dt)
    outcome["steps"] = fly_once(env, act, seed=seeds, options=options, on_step=record)
    positions, eulers, speeds, errors, true_errors, actions = (
        np.stack(a) if a else None for a in (positions, eulers, speeds, errors, true_errors, actions))
    rows, trajectories = [], []
    dt = core.dt
    for i in range(n):
        steps = int(outcome["steps"][i])
        success = bool(outcome["success"][i])
        row = {
            "test": numbers[i], "seed": seeds[i], **vehicles[i], "success": success,
            "failure": Failure(int(outcome["failure"][i])).label or "", "duration": steps * dt,
            "settling_time": math.nan, "horizontal_error": math.nan, "vertical_error": math.nan,
            "waypoints_reached": int(outcome["waypoints_reached"][i]) if course else math.nan,
            "completion_time": float(outcome["completion_time"][i]) if course else math.nan,
            "final_error": math.nan, "precise_success": False,
        }
        if course:  # each leg's duration (s), from spawn or the previous waypoint; NaN if not reached
            at = np.r_[0, outcome["reached_step"][i]].astype(float)
            at[at < 0] = math.nan
            row.update({f"{leg}_s": float(b - a) * dt for leg, a, b in zip(COURSE_LEGS, at[:-1], at[1:])})
        if settles:
            # Mean true distance to the target over the last second (waypoint); precise: within
            # 0.1 m and settled before the flight's end.
            row["final_error"] = final_error(true_errors[1 : steps + 1, i], dt)
            if success:
                row["settling_time"] = settling_time(speeds[: steps + 1, i], dt)
                row["horizontal_error"], row["vertical_error"] = final_errors(errors[1 : steps + 1, i], dt)
                row["precise_success"] = bool(row["final_error"] <= PRECISE_ERROR_M and row["settling_time"] < row["duration"])
        else:
            # The course: true distance to the last target (P, for a finished course) at the end.
            row["final_error"] = float(outcome["end_error"][i])
            row["precise_success"] = bool(success and row["final_error"] <= PRECISE_ERROR_M)
        rows.append(row)
        if config.record_trajectories:
            trajectories.append({
                "test": numbers[i], "success": success, "dt": dt,
                "position": positions[: steps + 1, i], "euler": eulers[: steps + 1, i], "error": errors[: steps + 1, i],
                "action": actions[:steps, i],
            })
    return rows, trajectories


def evaluate(controller: Controller, config: EvaluationConfig = EvaluationConfig(), *, progress: bool = True,
             on_tests: Callable[[int], None] | None = None) -> EvaluationResult:
    """Run the protocol: batches of ``config.batch_size`` tests until ``config.successes``
    successes or ``config.max_tests`` tests. ``on_tests(k)`` is told, as flights end, how many
    just ended (a caller's progress bar: it moves within a batch; a run that reaches its
    successes early keeps fewer tests than it flew in its last batch, never more than
    ``max_tests`` in all)."""
    started = time.perf_counter()
    rows: list[dict] = []
    trajectories: list[dict] = []
    successes = 0
    bar = tqdm(total=config.successes, desc=f"{controller.name} {config.task}", unit="success", disable=not progress, leave=False)
    with bar:
        while successes < config.successes and len(rows) < config.max_tests:
            n = min(config.batch_size, config.max_tests - len(rows))
            tell = None if on_tests is None else (lambda core, ended: ended.any() and on_tests(int(ended.sum())))
            batch_rows, batch_traj = fly_batch(controller, config, len(rows), n, tell)
            for k, row in enumerate(batch_rows):
                rows.append(row)
                if config.record_trajectories:
                    trajectories.append(batch_traj[k])
                successes += row["success"]
                if successes >= config.successes:
                    break
            bar.n = min(successes, config.successes)
            bar.set_postfix(tests=len(rows), rate=f"{successes / len(rows):.1%}")
            bar.refresh()
    summary = summarize(controller.name, config, rows)
    summary["wall_time_s"] = time.perf_counter() - started
    return EvaluationResult(controller.name, config, rows, summary, trajectories)


def summarize(controller: str, config: EvaluationConfig, rows: list[dict]) -> dict:
    """The summary of SPEC 8 over per-test rows."""
    ok = [r for r in rows if r["success"]]
    precise = sum(bool(r.get("precise_success", False)) for r in ok)
    tests = len(rows)
    failures = {f.label: sum(r["failure"] == f.label for r in rows) for f in Failure if f is not Failure.NONE}
    settle = mean_std([r["settling_time"] for r in ok])
    horizontal = mean_std([r["horizontal_error"] for r in ok])
    vertical = mean_std([r["vertical_error"] for r in ok])
    completion_mean, completion_ci = mean_ci95([r["completion_time"] for r in ok])
    completion_std = mean_std([r["completion_time"] for r in ok])[1]
    out = {
        "controller": controller,
        "task": config.task,
        "disturbances": config.with_disturbances,
        "seed": config.seed,
        "vehicles": config.vehicle_set,
        "target_successes": config.successes,
        "max_tests": config.max_tests,
        "tests": tests,
        "successes": len(ok),
        "success_rate": len(ok) / tests if tests else float("nan"),
        "precise_successes": precise,
        "precise_success_rate": precise / tests if tests else float("nan"),
        "failures": failures,
        "settling_time_mean": settle[0],
        "settling_time_std": settle[1],
        "horizontal_error_mean": horizontal[0],
        "horizontal_error_std": horizontal[1],
        "vertical_error_mean": vertical[0],
        "vertical_error_std": vertical[1],
        "completion_time_mean": completion_mean,
        "completion_time_std": completion_std,
        "completion_time_ci95": completion_ci,
        "config": config_record(config),
    }
    if config.task == "payload" and ok and f"{COURSE_LEGS[0]}_s" in ok[0]:  # the mean of each leg over the successes
        out["legs_mean_s"] = {leg: mean_std([r[f"{leg}_s"] for r in ok])[0] for leg in COURSE_LEGS}
    hz = config.rate_hz
    if isinstance(config.disturbances, dict) or config.control_hz is not None or hz != TASK_REGISTRY[config.task].mode("experiment").control_hz:
        out["effects"] = describe(parse_disturbances(config.disturbance_spec, 1))
        out["control_hz"] = hz
    return out


def config_record(config: EvaluationConfig) -> dict:
    """The config as written to summary.json; fields beyond the paper's appear only when set, so
    the paper's experiments write the same file as before they existed."""
    record = asdict(config)
    if record["control_hz"] is None:
        del record["control_hz"]
    return record
