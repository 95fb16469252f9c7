"""The robustness suite of SPEC 10 (``quadrl stress``): ladders of one disturbance at a time on
the payload course, where controllers separate.

For each controller, axis and level: ``tests`` flights of the payload course with the paper's
disturbances (sensor noise 0.05, motor delay 0.5) plus that axis' effect at that level. Test
``k`` is the same vehicle, start and noise stream for every controller and level (paired), so
two controllers' rates differ by what they do, not by what they drew. Every level of one axis
flies in one batch (per-vehicle severities). A test whose loaded vehicle cannot hover at the
level's motor cap and efficiency is *infeasible*: counted apart, left out of the rate.
Success rates carry a Wilson 95% interval.

Jobs are (controller, axis) pairs, run in worker processes (one per core, one thread each) or as
Ray tasks; each writes its own file under ``OUT/jobs`` atomically, so ``--resume`` re-runs only
what is missing, damaged or of another protocol.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from quadrl.envs.effects import EFFECTS, PAPER_DISTURBANCES
from quadrl.sim.vehicle import MAX_RPM, get_distribution

WILSON_Z = 1.959963984540054
"""z of a two-sided 95% interval [derived: the normal quantile at 0.975; SPEC 10 asks for Wilson 95%]."""


@dataclass(frozen=True)
class Axis:
    """One stress axis: an effect and its default ladder (the first level is the paper's condition)."""

    name: str
    levels: tuple[float, ...]
    unit: str
    description: str
    setting: Callable[[Any], dict]
    """Level(s) -> the effect mapping added to the paper's pair (a level may be an array)."""
    integer: bool = False
    counting: int = 1
    """Version of the rule this axis' tests are counted by (which are infeasible): a job file of
    another version is flown again. The motor fault's is 2 since round 19 (a weak motor limits all
    four in a hover, :func:`quadrl.sim.vehicle.hover_motors`; before, ``3 + f`` motors' worth)."""

    def effects(self, level) -> dict:
        return {**PAPER_DISTURBANCES, **self.setting(level)}


AXES: dict[str, Axis] = {
    a.name: a
    for a in (
        Axis("payload", (0.3, 0.6, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0), "fraction of the empty mass",
             "payload picked up (paper 0.3)", lambda v: {"payload": v}),
        Axis("noise", (0.05, 0.075, 0.1, 0.15, 0.2, 0.3), "std of every observation component",
             "sensor noise (paper 0.05)", lambda v: {"noise": v}),
        Axis("motor_delay", (0.5, 0.7, 0.8, 0.85, 0.9), "filter memory at 40 Hz",
             "motor delay (paper 0.5)", lambda v: {"motor_delay": v}),
        Axis("latency", (0, 1, 2, 3, 4, 5), "control steps", "action latency (paper 0)",
             lambda v: {"latency": v}, integer=True),
        Axis("wind", (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3), "fraction of the weight",
             "steady horizontal wind, direction drawn per test", lambda v: {"wind": {"strength": v}}),
        Axis("gust", (0.0, 0.05, 0.1, 0.15), "std, fraction of the weight",
             "Ornstein-Uhlenbeck gusts, tau 1 s, no mean", lambda v: {"wind": {"gust": v}}),
        Axis("motor_fault", (1.0, 0.8, 0.6, 0.5, 0.4, 0.3, 0.25, 0.2), "efficiency of one motor",
             "one motor weakened from the start, motor drawn per test", lambda v: {"motor_fault": v}, counting=2),
        Axis("rpm_max", (MAX_RPM, 9000.0, 8000.0, 7000.0, 6000.0, 5500.0, 5000.0), "RPM",
             "motor speed cap (paper model 10646)", lambda v: {"rpm_max": v}),
        Axis("inertia_scale", (1.0, 0.5, 0.2, 0.1, 0.05, 0.02), "factor on every inertia term",
             "inertia scaled toward agile vehicles (paper 1)", lambda v: {"inertia_scale": v}),
    )
}
"""Every stress axis by name, in the order of the figure's panels. The ladders [chosen] start at
the paper's condition and, as SPEC 10 asks, go on until the best shipped controller falls below 50%
and stop there (:func:`ladder_ends` checks it; ``tests/test_stress.py`` holds the README's run at
seed 0 to it), with their steps where the controllers part. First set from a 40-test run of every
shipped controller; the wind ladder was moved up (0.025-0.15 to 0.05-0.25 of the weight) once the
learned controllers flew with their position integral (the fixed-vehicle policy then held 68% at
0.15, 200 tests). Once the adaptive controller shipped, five ladders no longer ended where the rule
puts their end (200 tests at seed 0): payload, latency, wind and rpm_max ended with it still at
64, 53, 70 and 51%, so they go on to 3.5 (47%), 5 steps (1.5%), 0.3 (17%) and 5000 RPM (25%);
motor_delay went one level past the first below 50% (0.9, where every controller fails) and gust
two (0.15, the cascade 34%), so 0.95 and 0.2, 0.3 (every controller at 0-4.5%) are gone. Averaged
over the diagonal reflections as well, the adaptive controller held 53% at a payload of 3.5, so
that ladder goes on to 4.0 (44%; 4.5: 28%). Counted by the hover rule (round 19: a weak motor
limits all four, so 63% of the tests at 0.3 are infeasible), the best controller still flew 81%
of the feasible tests at 0.3, so the motor-fault ladder goes on to 0.2 (the fixed-vehicle policy
at 0.25 / 0.2: 63 / 35%, of 52 and 23 feasible tests; at 0.15 3 are). With its motor allocation
(round 20) the adaptive controller holds 48.5% at a payload of 3.5 (33 of 68 feasible tests) and
49% at 5500 RPM (28 of 57), the best there, so those two ladders end there again: 4.0 (35%) and
5000 RPM (16%) are gone. With the allocation's yaw pattern left out of its excess and a dead band
on the applied deficit (round 21) it holds 51.5% at 3.5 and 51% at 5500 RPM, so they go on to 4.0
and 5000 RPM again."""

DEFAULT_TESTS = 200
"""Tests per controller, axis and level [SPEC 10: N tests, default 200]."""
CHUNK_TESTS = 200
"""Tests of one axis flown together, times the number of levels [chosen: a step's fixed Python
cost is shared by up to 1200 vehicles; measured 118 against 84 flights/s for the fully-learned
policy at 1200 against 300 vehicles a batch, 266 against 167 for the pose PID]."""


def default_controllers() -> tuple[str, ...]:
    """Every shipped controller the suite compares (the adaptive one once a policy of it ships;
    RAPTOR where its extra is installed)."""
    names = ["fully-learned", "cascade", "fixed", "pose-pid"]
    from quadrl.controllers.learned import shipped_policy_path
    from quadrl.controllers.raptor import raptor_available

    if shipped_policy_path("adaptive").exists():
        names.append("adaptive")

    if raptor_available():
        names.append("raptor")
    return tuple(names)


def parse_levels(items: list[str] | None) -> dict[str, tuple[float, ...]]:
    """``AXIS=v1,v2,...`` strings to ladders, each checked: a known axis, at least one level,
    numbers the axis' effect accepts."""
    out: dict[str, tuple[float, ...]] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--levels {item!r} must look like AXIS=v1,v2,... (axes: {', '.join(AXES)})")
        name, _, values = item.partition("=")
        name = name.strip()
        if name not in AXES:
            raise ValueError(f"--levels: unknown axis {name!r}; choose from {', '.join(AXES)}")
        parts = [v.strip() for v in values.split(",") if v.strip()]
        if not parts:
            raise ValueError(f"--levels {name}= is an empty ladder: give at least one level")
        try:
            levels = tuple(float(v) for v in parts)
        except ValueError:
            raise ValueError(f"--levels {name}={values!r}: every level must be a number") from None
        out[name] = levels
    return out


@dataclass(frozen=True)
class StressConfig:
    """One run of the robustness suite."""

    controllers: tuple[str, ...] = ()
    """Controller names; empty: :func:`default_controllers`."""
    axes: tuple[str, ...] = tuple(AXES)
    levels: dict[str, tuple[float, ...]] = field(default_factory=dict)
    """Ladders replacing the defaults of some axes."""
    tests: int = DEFAULT_TESTS
    """Flights per controller, axis and level."""
    vehicles: str = "payload-experiment"
    control_hz: float | None = None
    """None: the vehicle set's rate (agile: 100 Hz) or the course's 40 Hz."""
    seed: int = 0
    policy: str | None = None
    """A policy file (``quadrl train``) for the one learned controller among ``controllers``
    (:data:`POLICY_CONTROLLERS`); None: the shipped policies."""
    gains: str | None = None
    """A gains file or shipped name for the one controller among ``controllers`` that has PID
    gains (:data:`GAINS_CONTROLLERS`; the cascade's are its velocity PID's); None: shipped."""

    def __post_init__(self):
        if not self.axes:
            raise ValueError(f"axes is empty; choose from {', '.join(AXES)}")
        for a in self.axes:
            if a not in AXES:
                raise ValueError(f"axis {a!r} is unknown; choose from {', '.join(AXES)}")
        for a, ladder in self.levels.items():
            if a not in AXES:
                raise ValueError(f"levels: axis {a!r} is unknown; choose from {', '.join(AXES)}")
            if not ladder:
                raise ValueError(f"levels[{a!r}] is an empty ladder: give at least one level")
            # The effect itself checks each level (range, whole steps) with its own message.
            from quadrl.envs.effects import parse_disturbances

            for level in ladder:
                parse_disturbances(AXES[a].setting(level), 1)
        if isinstance(self.tests, bool) or not isinstance(self.tests, (int, np.integer)) or self.tests < 1:
            raise ValueError(f"tests = {self.tests!r} must be a whole number >= 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed = {self.seed!r} must be a whole number >= 0")
        get_distribution(self.vehicles)
        from quadrl.envs.tasks import TASKS

        TASKS["payload"].setup("experiment", self.vehicles, True, self.control_hz)  # checks the rate
        self.file_targets()  # an option that fits no controller, or several, is refused here

    def file_targets(self) -> dict[str, dict[str, str]]:
        """``{controller: {"policy"|"gains": file}}``: which flown controller each given file
        replaces. ``ValueError`` (one line) where ``policy`` or ``gains`` fits none of
        :meth:`names` or more than one."""
        out: dict[str, dict[str, str]] = {}
        for option, value, fits in (("policy", self.policy, POLICY_CONTROLLERS), ("gains", self.gains, GAINS_CONTROLLERS)):
            if value is None:
                continue
            targets = [c for c in self.names() if c in fits]
            if len(targets) != 1:
                flown = ", ".join(self.names())
                raise ValueError(f"--{option} replaces the {option} of exactly one flown controller of {', '.join(fits)}; "
                                 f"the controllers flown ({flown}) have {len(targets)}: choose one with --controllers")
            out.setdefault(targets[0], {})[option] = str(value)
        return out

    def ladder(self, axis: str) -> tuple[float, ...]:
        return tuple(self.levels.get(axis, AXES[axis].levels))

    def names(self) -> tuple[str, ...]:
        return self.controllers or default_controllers()

    def sets_the_ladders(self) -> bool:
        """Whether this is the run the built-in ladders are held to (SPEC 10: the shipped
        controllers; the README's protocol: seed 0, the default tests, vehicles and rate). At
        another seed a ladder's end moves with the noise of 200 tests."""
        default = StressConfig()
        return (not self.controllers and self.seed == default.seed and self.tests == default.tests
                and self.vehicles == default.vehicles and self.control_hz == default.control_hz)


POLICY_CONTROLLERS = ("fully-learned", "fixed", "cascade", "adaptive")
"""Controllers ``StressConfig.policy`` (``--policy``) can replace the shipped policy of."""
GAINS_CONTROLLERS = ("pose-pid", "velocity-pid", "cascade")
"""Controllers ``StressConfig.gains`` (``--gains``) can replace the gains of: the PIDs' own, the
cascade's velocity PID's (instead of the gains its policy was trained with)."""


def _file_digest(value: str | None) -> str | None:
    """SHA-256 of a file's bytes; a shipped name (no such file) stands for itself."""
    if value is None:
        return None
    path = Path(value)
    if not path.is_file():
        return f"name:{value}"
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class Job:
    controller: str
    axis: str
    levels: tuple[float, ...]
    tests: int
    vehicles: str
    control_hz: float | None
    seed: int
    policy: str | None = None
    """The controller's policy file; None: the shipped one."""
    gains: str | None = None
    """The controller's (the cascade's velocity PID's) gains file or name; None: shipped."""

    def identity(self) -> dict:
        """The job as its file records it: every field, ``policy`` and ``gains`` only when given
        (so the files of shipped controllers stay those of before these options)."""
        return {k: v for k, v in asdict(self).items() if not (k in ("policy", "gains") and v is None)}

    @property
    def key(self) -> str:
        """What makes a job's file valid for this protocol (its content, not its name): the
        fields, the bytes of a policy or gains file (edited in place, it no longer fits) and of
        the shipped files the controller reads otherwise (a re-shipped policy is flown again)."""
        from quadrl.controllers import shipped_files

        identity = self.identity()
        for k in ("policy", "gains"):
            if k in identity:
                identity[f"{k}_sha256"] = _file_digest(identity[k])
        shipped = [_file_digest(str(p)) for p in shipped_files(self.controller)]
        if shipped:
            identity["shipped_sha256"] = shipped
        if AXES[self.axis].counting > 1:  # the files of the axes whose counting never changed stay valid
            identity["counting"] = AXES[self.axis].counting
        return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]

    @property
    def flights(self) -> int:
        return self.tests * len(self.levels)


def jobs_for(config: StressConfig) -> list[Job]:
    files = config.file_targets()
    return [Job(c, a, config.ladder(a), config.tests, config.vehicles, config.control_hz, config.seed,
                files.get(c, {}).get("policy"), files.get(c, {}).get("gains"))
            for c in config.names() for a in config.axes]


def load_controller(name: str, policy: str | None = None, gains: str | None = None, integral: bool = True,
                    symmetry: bool = True, allocation: bool = True):
    """``controllers.load(name)`` with a policy file (learned controllers) and gains (the PIDs;
    for the cascade, its velocity PID's, replacing the gains its policy was trained with);
    ``integral=False``: a learned controller without its position integral (the paper's);
    ``symmetry=False``: without the mirror average its policy file asks for (:mod:`quadrl.policy.symmetry`);
    ``allocation=False``: without the motor allocation its policy file asks for (:mod:`quadrl.policy.allocation`).
    ``ValueError`` (one line) for a file the loaders refuse or an option the controller lacks."""
    from quadrl import controllers

    if not integral and name not in POLICY_CONTROLLERS:
        raise ValueError(f"--no-integral is for the learned controllers ({', '.join(POLICY_CONTROLLERS)}), not {name!r}")
    if not symmetry and name not in POLICY_CONTROLLERS:
        raise ValueError(f"--no-symmetry is for the learned controllers ({', '.join(POLICY_CONTROLLERS)}), not {name!r}")
    if not allocation and name not in POLICY_CONTROLLERS:
        raise ValueError(f"--no-allocation is for the learned controllers ({', '.join(POLICY_CONTROLLERS)}), not {name!r}")
    learned = {**({} if integral else {"integral": False}), **({} if symmetry else {"symmetry": False}),
               **({} if allocation else {"allocation": False})}
    if policy is not None and name not in POLICY_CONTROLLERS:
        raise ValueError(f"--policy is for the learned controllers ({', '.join(POLICY_CONTROLLERS)}), not {name!r}"
                         + ("; a PID takes --gains" if name in GAINS_CONTROLLERS else ""))
    if gains is not None and name not in GAINS_CONTROLLERS:
        raise ValueError(f"--gains is for the PIDs and the cascade's velocity PID ({', '.join(GAINS_CONTROLLERS)}), not {name!r}"
                         + ("; a learned controller takes --policy" if name in POLICY_CONTROLLERS else ""))
    if policy is not None:
        try:
            controller = controllers.load(name, policy=policy, **learned)
        except ValueError as err:
            raise ValueError(f"--policy: {err}") from None
    elif name != "cascade" and gains is not None:
        try:
            return controllers.load(name, gains=gains)
        except ValueError as err:
            raise ValueError(f"--gains: {err}") from None
    else:
        controller = controllers.load(name, **learned)
    if gains is not None:  # the cascade: its velocity PID flies these gains
        from quadrl.controllers.pose_pid import VelocityPID

        try:
            controller.pid = VelocityPID(gains)
        except ValueError as err:
            raise ValueError(f"--gains: {err}") from None
    return controller


def wilson(successes: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; (nan, nan) for n = 0."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _level_options(axis: Axis, level_per_vehicle: np.ndarray) -> dict:
    """Reset options giving each vehicle its level of the axis' effect."""
    values = level_per_vehicle.astype(np.int64).tolist() if axis.integer else level_per_vehicle
    return {"disturbances": axis.setting(values)}


def run_job(job: Job, progress: Callable[[int], None] | None = None) -> dict:
    """Fly one (controller, axis) job: every level, ``job.tests`` tests each, in chunks. Returns
    the job's record (counts per level)."""
    from quadrl import controllers
    from quadrl.eval.protocol import EvaluationConfig, fly_batch

    axis = AXES[job.axis]
    controller = (load_controller(job.controller, job.policy, job.gains) if job.policy is not None or job.gains is not None
                  else controllers.load(job.controller))
    config = EvaluationConfig(task="payload", disturbances=axis.effects(job.levels[0]), seed=job.seed,
                              vehicles=job.vehicles, control_hz=job.control_hz)
    levels = np.asarray(job.levels, dtype=np.float64)
    counts = {lv: {"tests": 0, "successes": 0, "infeasible": 0, "infeasible_successes": 0} for lv in range(len(levels))}
    started = time.perf_counter()
    for first in range(0, job.tests, CHUNK_TESTS):
        tests = list(range(first, min(job.tests, first + CHUNK_TESTS)))
        per_level = np.repeat(np.arange(len(levels)), len(tests))
        numbers = tests * len(levels)
        feasible: list[np.ndarray] = []

        def on_step(core, ended):
            if not feasible:
                feasible.append(core.feasible().copy())
            elif progress is not None and ended.any():
                progress(int(ended.sum()))

        rows, _ = fly_batch(controller, config, 0, len(numbers), on_step, tests=numbers,
                            options=_level_options(axis, levels[per_level]))
        for k, row in enumerate(rows):
            c = counts[int(per_level[k])]
            c["tests"] += 1
            if not feasible[0][k]:
                c["infeasible"] += 1
                c["infeasible_successes"] += bool(row["success"])
            else:
                c["successes"] += bool(row["success"])
    return {"job": job.identity(), "key": job.key, "wall_time_s": time.perf_counter() - started,
            "counts": [counts[i] for i in range(len(levels))]}


def job_path(out: Path, job: Job) -> Path:
    return out / "jobs" / f"{job.controller}-{job.axis}.json"


NOT_FLOWN = "not flown yet"
""":func:`job_problem`'s reason for a job without a file (nothing to say on ``--resume``)."""


def job_problem(path: Path, job: Job) -> tuple[dict | None, str | None]:
    """``(record, None)`` for a finished job's file that fits ``job``, else ``(None, why)``: missing,
    damaged, of another protocol (fields, files) or with other counts."""
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        return None, NOT_FLOWN
    except (OSError, ValueError) as err:
        return None, f"unreadable ({type(err).__name__})"
    if not isinstance(record, dict) or record.get("job") != json.loads(json.dumps(job.identity())):
        return None, "another job (controller, axis, levels, tests, vehicles, rate, seed or files)"
    if record.get("key") != job.key:
        return None, ("flown with other files (the policy or gains it names, or the shipped ones, have changed since) "
                      "or counted by an older rule")
    counts = record.get("counts")
    if not isinstance(counts, list) or len(counts) != len(job.levels) or any(
            not isinstance(c, dict) or c.get("tests") != job.tests for c in counts):
        return None, "its counts do not match its levels and tests"
    return record, None


def load_job(path: Path, job: Job) -> dict | None:
    """A finished job's record, or None when it is missing, damaged or of another protocol."""
    return job_problem(path, job)[0]


def rows_from(records: list[dict]) -> list[dict]:
    """The stress.csv rows of finished job records."""
    rows = []
    for rec in records:
        job = rec["job"]
        for level, c in zip(job["levels"], rec["counts"]):
            feasible = c["tests"] - c["infeasible"]
            lo, hi = wilson(c["successes"], feasible)
            rows.append({
                "controller": job["controller"], "axis": job["axis"], "level": level, "tests": c["tests"],
                "successes": c["successes"], "infeasible": c["infeasible"],
                "success_rate": c["successes"] / feasible if feasible else float("nan"),
                "ci_low": lo, "ci_high": hi,
            })
    return rows


def thresholds(rows: list[dict]) -> dict:
    """For each controller and axis, the first level of the ladder where its success rate falls
    below 90% and below 50% (None: never on this ladder)."""
    out: dict = {}
    for row in rows:
        entry = out.setdefault(row["controller"], {}).setdefault(row["axis"], {"below_90": None, "below_50": None})
        rate = row["success_rate"]
        for key, bound in (("below_90", 0.9), ("below_50", 0.5)):
            if entry[key] is None and rate == rate and rate < bound:
                entry[key] = row["level"]
    return out


LADDER_END = 0.5
"""Success rate below which an axis' ladder ends [SPEC 10: "its ladder goes on until the best
shipped controller is below 50%"]."""


def ladder_ends(rows: list[dict]) -> dict:
    """Each axis' ladder against SPEC 10's rule (it goes on until the best controller flown falls
    below 50%, and ends there): the best success rate at every level (nan where every test was
    infeasible), the first level where it is below 50% (None: it never is) and how many levels of
    the ladder follow that one (0 where the ladder ends as the rule asks)."""
    rates: dict[str, dict] = {}
    for row in rows:  # in ladder order: every job's rows follow its levels
        rates.setdefault(row["axis"], {}).setdefault(row["level"], []).append(float(row["success_rate"]))
    out = {}
    for axis, levels in rates.items():
        order = list(levels)
        best = [max((r for r in levels[level] if r == r), default=float("nan")) for level in order]
        below = next((i for i, rate in enumerate(best) if rate < LADDER_END), None)
        out[axis] = {"best": best,
                     "first_below_50": None if below is None else order[below],
                     "levels_past": 0 if below is None else len(order) - 1 - below}
    return out


def ladder_notes(ends: dict) -> list[str]:
    """One line per ladder that :func:`ladder_ends` finds off SPEC 10's rule, saying which way."""
    lines = []
    for axis, end in ends.items():
        if end["first_below_50"] is None:
            lines.append(f"ladder {axis}: the best controller is still at {end['best'][-1]:.0%} at its last level; "
                         f"SPEC 10 has a ladder go on until the best falls below 50% (try --levels {axis}=...)")
        elif end["levels_past"]:
            lines.append(f"ladder {axis}: the best controller falls below 50% at {float(end['first_below_50']):g} and the ladder "
                         f"goes {end['levels_past']} level(s) further; SPEC 10 has it end there")
    return lines


_progress_queue = None


def _init_worker(queue=None) -> None:
    # One core each: the workers together use the machine's cores, never more.
    global _progress_queue
    _progress_queue = queue
    os.environ["OMP_NUM_THREADS"] = "1"
    from quadrl.parallel import set_sim_threads

    set_sim_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _run_job_file(job: Job, path: str) -> dict:
    from quadrl.io import write_json

    queue = _progress_queue
    record = run_job(job, None if queue is None else queue.put)
    write_json(path, record)
    return record


def run_jobs(jobs: list[Job], out: Path, *, backend: str = "local", workers: int | None = None,
             progress: bool = True, resume: bool = False) -> list[dict]:
    """Run the jobs (reusing valid finished ones with ``resume``); records in the jobs' order."""
    from tqdm.auto import tqdm

    from quadrl.parallel import available_cores

    records: dict[int, dict] = {}
    todo = []
    for i, job in enumerate(jobs):
        rec, why = job_problem(job_path(out, job), job) if resume else (None, None)
        if rec is not None:
            records[i] = rec
        else:
            if why is not None and why != NOT_FLOWN:
                print(f"stress --resume: {job_path(out, job).relative_to(out)}: {why}; flying it again", file=sys.stderr, flush=True)
            todo.append(i)
    total = sum(j.flights for j in jobs)
    bar = tqdm(total=total, initial=sum(jobs[i].flights for i in records), desc="stress", unit="test",
               disable=not progress, smoothing=0.05)
    with bar:
        if backend == "ray":
            records.update(_run_ray(jobs, todo, out, bar))
        elif backend == "local":
            n_workers = workers or min(available_cores(), max(1, len(todo)))
            if n_workers <= 1 or len(todo) <= 1:
                _init_threads_here()
                for i in todo:
                    record = run_job(jobs[i], bar.update)
                    from quadrl.io import write_json

                    write_json(job_path(out, jobs[i]), record)
                    records[i] = record
            else:
                import multiprocessing
                import queue as queue_module

                from quadrl.io import process_pool

                progress_queue = multiprocessing.get_context().Queue()
                with process_pool(n_workers, _init_worker, (progress_queue,)) as pool:
                    futures = {pool.submit(_run_job_file, jobs[i], str(job_path(out, jobs[i]))): i for i in todo}
                    pending = set(futures)
                    while pending:
                        done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                        moved = 0
                        while True:
                            try:
                                moved += progress_queue.get_nowait()
                            except queue_module.Empty:
                                break
                        bar.update(moved)
                        for f in done:
                            records[futures[f]] = f.result()
                # Each flight was counted once through the queue; what is still in it arrives late.
                bar.update(total - bar.n)
        else:
            raise ValueError(f"backend = {backend!r} must be 'local' or 'ray'")
    return [records[i] for i in range(len(jobs))]


def _init_threads_here() -> None:
    try:
        import torch

        from quadrl.parallel import available_cores

        torch.set_num_threads(max(1, available_cores()))
    except ImportError:
        pass


def _run_ray(jobs: list[Job], todo: list[int], out: Path, bar) -> dict[int, dict]:
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'quadrl[ray]'") from None
    if not ray.is_initialized():
        ray.init(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)

    @ray.remote(num_cpus=1)
    def remote(job: Job, path: str) -> dict:
        _init_worker()
        return _run_job_file(job, path)

    refs = {remote.remote(jobs[i], str(job_path(out, jobs[i]))): i for i in todo}
    records = {}
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            i = refs[ref]
            records[i] = ray.get(ref)
            bar.update(jobs[i].flights)
    return records


def stress(config: StressConfig, out: str | Path, *, backend: str = "local", workers: int | None = None,
           progress: bool = True, resume: bool = False, command: str = "") -> dict:
    """Run the suite and write ``stress.csv``, ``stress.json`` and ``stress.png`` under ``out``.
    ``stress.json`` holds, beside the run's identity, where each controller falls below 90% and
    50%, where each ladder ends against SPEC 10's rule (:func:`ladder_ends`; for the run that sets
    the built-in ladders, :func:`ladder_notes` of those off it) and, for each flown beside the
    paper's three, :func:`~quadrl.eval.separation.separations`."""
    from quadrl.eval.separation import separations
    from quadrl.io import git_commit, write_csv, write_json

    out = Path(out)
    started = time.perf_counter()
    jobs = jobs_for(config)
    records = run_jobs(jobs, out, backend=backend, workers=workers, progress=progress, resume=resume)
    rows = rows_from(records)
    write_csv(out / "stress.csv", rows)
    ends = ladder_ends(rows)
    meta = {
        "command": command, "commit": git_commit(), "config": {**asdict(config), "controllers": list(config.names())},
        "ladders": {a: list(config.ladder(a)) for a in config.axes},
        "axes": {a: {"unit": AXES[a].unit, "description": AXES[a].description} for a in config.axes},
        "base_disturbances": PAPER_DISTURBANCES, "thresholds": thresholds(rows), "ladder_ends": ends,
        "ladder_notes": ladder_notes({a: end for a, end in ends.items() if a not in config.levels})
        if config.sets_the_ladders() else [],
        "separation": separations(rows),
        "wall_time_s": time.perf_counter() - started, "backend": backend,
    }
    write_json(out / "stress.json", meta)
    from quadrl.report.stress_figure import plot_stress

    plot_stress(rows, out / "stress.png", units={a: AXES[a].unit for a in config.axes})
    meta["rows"] = rows
    return meta


__all__ = ["AXES", "EFFECTS", "GAINS_CONTROLLERS", "POLICY_CONTROLLERS", "StressConfig", "ladder_ends", "ladder_notes", "load_controller",
           "parse_levels", "stress", "wilson"]
