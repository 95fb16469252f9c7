"""CMA-ES tuning of the PID gains with pycma, the paper's procedure [paper 4.1.1, SPEC 6].

CMA-ES searches an unbounded vector ``x``; each coordinate maps into its bounds by
``value = lb + (ub - lb) (1 - cos x) / 2``. sigma0 = 2.0, pycma's default population, 1000
iterations, the same 100 training-set vehicles for every candidate.

A run checkpoints every few iterations, each write atomic: a JSON file (behind a SHA-256 header,
:func:`quadrl.io.read_checked`) with the configuration, pycma's options and, for every finished
iteration, the fitness of each candidate and a SHA-256 of the candidates. Nothing in it is code.
``resume=True`` re-creates the strategy with the same seed and replays ask/tell with the recorded
fitnesses (pycma is deterministic given its seed; each replayed population is checked against
its recorded hash), so an interrupted run continues exactly where it stopped and reaches the
same result as an uninterrupted one.

The population is scored by worker processes that end with the tuning process, however it ends
(:func:`quadrl.io.process_pool`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import cma
import numpy as np
from tqdm.auto import tqdm

from quadrl import __version__
from quadrl.controllers.gains import GAIN_NAMES, TRAJECTORY_NAMES, PIDGains, save_gains
from quadrl.io import atomic_write_checked, git_commit, process_pool, read_checked, write_csv
from quadrl.tune import fitness

# [paper 4.1.1, SPEC 6] Search bounds, in the search-vector order of GAIN_NAMES (+ T_e, r_t).
_GAIN_UPPER = 10.0
_POSE_LOWER = {"kp_xy": 0.1, "kp_z": 0.5, "kp_rp": 1.0, "kp_yaw": 0.5}
_VELOCITY_LOWER = {**_POSE_LOWER, "kp_yaw": 5.0}
_TRAJECTORY_BOUNDS = {"T_e": (1.0, 10.0), "r_t": (0.0, 0.5)}

SIGMA0 = 2.0  # [paper 4.1.1]
ITERATIONS = 1000  # [paper 4.1.1]

POSE_START = {
    "kp_xy": 0.5, "kp_z": 5.0, "ki_xy": 0.0, "ki_z": 2.0, "kd_xy": 0.5, "kd_z": 1.0,
    "kp_rp": 8.0, "kp_yaw": 2.0, "ki_rp": 0.0, "ki_yaw": 0.0, "kd_rp": 3.0, "kd_yaw": 2.0,
    "T_e": 8.0, "r_t": 0.3,
}
"""Hand-tuned start of the pose PID search [chosen, SPEC 6: "a hand-tuned vector that completes
the waypoint task at least once"]: round numbers near a critically damped attitude loop; it
completes the waypoint experiment on every one of the 100 evaluation vehicles (test_tune.py)."""

VELOCITY_START_GAIN = 5.0  # [paper 4.1.1] every gain 5.0


def search_names(controller: str) -> tuple[str, ...]:
    return GAIN_NAMES + (TRAJECTORY_NAMES if controller == "pose-pid" else ())


def bounds(controller: str) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the search vector."""
    lower_gains = _POSE_LOWER if controller == "pose-pid" else _VELOCITY_LOWER
    lower, upper = [], []
    for name in search_names(controller):
        if name in _TRAJECTORY_BOUNDS:
            lo, hi = _TRAJECTORY_BOUNDS[name]
        else:
            lo, hi = lower_gains.get(name, 0.0), _GAIN_UPPER
        lower.append(lo)
        upper.append(hi)
    return np.array(lower), np.array(upper)


def to_values(x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Cosine map of the unbounded search space onto the bounds (any ``x`` lands inside)."""
    return lower + (upper - lower) * (1.0 - np.cos(x)) / 2.0


def to_search(values: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """A preimage in ``[0, pi]`` of ``values`` under :func:`to_values`."""
    frac = (np.asarray(values, dtype=np.float64) - lower) / (upper - lower)
    if np.any(frac < 0.0) or np.any(frac > 1.0):
        raise ValueError(f"start values {values} must lie within the search bounds [{lower}, {upper}]")
    return np.arccos(1.0 - 2.0 * frac)


def start_values(controller: str) -> np.ndarray:
    if controller == "pose-pid":
        return np.array([POSE_START[k] for k in search_names(controller)])
    return np.full(len(GAIN_NAMES), VELOCITY_START_GAIN)


@dataclass(frozen=True)
class TuneConfig:
    """One CMA-ES tuning run."""

    controller: str = "pose-pid"
    """``pose-pid`` or ``velocity-pid``."""
    iterations: int = ITERATIONS
    """CMA-ES iterations (generations) [paper 4.1.1: 1000]."""
    seed: int = 1
    """pycma's seed (> 0; pycma reads 0 as "from the clock")."""
    vehicles: int = 100
    """Evaluation vehicles [paper 4.1.1: 100]."""
    popsize: int | None = None
    """Candidates per iteration; None: pycma's default, 4 + 3 ln(dimension)."""
    checkpoint_every: int = 10
    """Iterations between checkpoints."""
    workers: int = 0
    """Processes sharing each population; 0: one per CPU core."""

    def __post_init__(self):
        if self.controller not in ("pose-pid", "velocity-pid"):
            raise ValueError(f"controller = {self.controller!r} must be 'pose-pid' or 'velocity-pid'")
        for name, lo in (("iterations", 1), ("seed", 1), ("vehicles", 1), ("checkpoint_every", 1), ("workers", 0)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < lo:
                raise ValueError(f"{name} = {value!r} must be an integer >= {lo}")
        if self.popsize is not None and (not isinstance(self.popsize, (int, np.integer)) or self.popsize < 2):
            raise ValueError(f"popsize = {self.popsize!r} must be an integer >= 2 or None")


RESULT_FIELDS = ("controller", "seed", "vehicles", "popsize")
"""The settings a resumed run must share with its checkpoint (the others change only speed or
length)."""

# Worker-side state: each process builds the evaluation set once.
_WORKER_SET: dict = {}


def _score(args) -> np.ndarray:
    controller, n_vehicles, values = args
    key = n_vehicles
    if key not in _WORKER_SET:
        _WORKER_SET[key] = fitness.evaluation_set(n_vehicles)
    fn = fitness.pose_fitness if controller == "pose-pid" else fitness.velocity_fitness
    return fn(values, _WORKER_SET[key])


class PopulationScorer:
    """Scores a population, split over worker processes when there is more than one."""

    def __init__(self, config: TuneConfig):
        self.config = config
        self.workers = config.workers or (os.cpu_count() or 1)
        self.pool = process_pool(self.workers) if self.workers > 1 else None

    def __call__(self, values: np.ndarray) -> np.ndarray:
        if self.pool is None:
            return _score((self.config.controller, self.config.vehicles, values))
        parts = [p for p in np.array_split(values, self.workers) if len(p)]
        jobs = [(self.config.controller, self.config.vehicles, p) for p in parts]
        return np.concatenate(list(self.pool.map(_score, jobs)))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


CHECKPOINT_KIND = "tune-checkpoint"


def checkpoint_path(out: Path) -> Path:
    """``<out>.checkpoint``: one header line with its SHA-256, then JSON."""
    return out.with_name(out.stem + ".checkpoint")


def log_path(out: Path) -> Path:
    return out.with_name(out.stem + ".log.csv")


def candidates_sha256(xs) -> str:
    """SHA-256 of a population (float64, row by row): what a replayed ask must give again."""
    return hashlib.sha256(np.ascontiguousarray(np.asarray(xs, dtype=np.float64)).tobytes()).hexdigest()


def tune(config: TuneConfig, out: str | Path, *, resume: bool = False, progress: bool = True) -> PIDGains:
    """Run (or resume) a tuning and write the gains file ``out``, its fitness log
    ``<out>.log.csv`` and its checkpoint ``<out>.checkpoint``. Returns the best gains."""
    out = Path(out)
    ckpt = checkpoint_path(out)
    lower, upper = bounds(config.controller)
    x0 = to_search(start_values(config.controller), lower, upper)
    if resume:
        if not ckpt.exists():
            legacy = ckpt.with_name(ckpt.name + ".pkl")
            older = f" ({legacy.name} there is from an older quadrl, which pickled it: it is not read)" if legacy.exists() else ""
            raise ValueError(f"--resume: no checkpoint at {ckpt}{older}; start without --resume")
        saved = read_tune_checkpoint(ckpt)
        for key in RESULT_FIELDS:
            if saved["config"][key] != getattr(config, key):
                raise ValueError(f"--resume: checkpoint {ckpt} was made with {key} = {saved['config'][key]!r}, not {getattr(config, key)!r}")
        done = len(saved["iterations"])
        if done > config.iterations:
            raise ValueError(f"--resume: checkpoint {ckpt} has {done} iterations done, more than iterations = {config.iterations}; "
                             f"ask for at least {done} (exactly {done} rewrites the gains from it)")
        options = saved["options"]
        expected = {"seed": config.seed, "verbose": -9, **({"popsize": config.popsize} if config.popsize else {})}
        maxiter = options.get("maxiter")
        if {k: v for k, v in options.items() if k != "maxiter"} != expected or not isinstance(maxiter, int) or maxiter < 1:
            raise ValueError(f"--resume: checkpoint {ckpt} holds pycma options {options}, not those of this run ({expected} and maxiter); "
                             "start again without --resume")
        es = cma.CMAEvolutionStrategy(x0, SIGMA0, options)
        iterations = replay(es, saved["iterations"], ckpt, saved.get("cma_version"))
        history, wall = saved["history"], saved["wall_time_s"]
    else:
        options = {"seed": config.seed, "verbose": -9, "maxiter": config.iterations}
        if config.popsize:
            options["popsize"] = config.popsize
        es = cma.CMAEvolutionStrategy(x0, SIGMA0, options)
        iterations, history, wall = [], [], 0.0

    scorer = PopulationScorer(config)
    started = time.perf_counter() - wall
    bar = tqdm(total=config.iterations, initial=len(history), desc=f"tune {config.controller}", unit="it", disable=not progress)
    try:
        while len(history) < config.iterations:
            xs = es.ask()
            scores = scorer(to_values(np.array(xs), lower, upper))
            es.tell(xs, scores.tolist())
            iterations.append({"fitness": [float(f) for f in scores], "candidates_sha256": candidates_sha256(xs)})
            history.append({
                "iteration": len(history) + 1, "best": float(scores.min()), "median": float(np.median(scores)),
                "best_so_far": float(es.result.fbest), "sigma": float(es.sigma),
                "elapsed_s": time.perf_counter() - started,
            })
            bar.update(1)
            bar.set_postfix(best=f"{es.result.fbest:.4g}", median=f"{history[-1]['median']:.4g}")
            if len(history) % config.checkpoint_every == 0 or len(history) == config.iterations:
                _checkpoint(ckpt, out, config, options, iterations, history, time.perf_counter() - started)
    finally:
        bar.close()
        scorer.close()

    best_values = to_values(np.asarray(es.result.xbest), lower, upper)
    names = search_names(config.controller)
    gains = PIDGains(
        config.controller,
        {k: float(v) for k, v in zip(names, best_values) if k in GAIN_NAMES},
        {k: float(v) for k, v in zip(names, best_values) if k in TRAJECTORY_NAMES},
        {
            "source": f"quadrl tune {config.controller}",
            "seed": config.seed, "iterations": len(history), "popsize": es.popsize, "sigma0": SIGMA0,
            "vehicles": config.vehicles, "evaluation_set_seed": fitness.EVALUATION_SET_SEED,
            "best_fitness": float(es.result.fbest), "start": dict(zip(names, start_values(config.controller).tolist())),
            "wall_time_s": history[-1]["elapsed_s"] if history else 0.0,
            "commit": git_commit(), "quadrl_version": __version__, "cma_version": cma.__version__,
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        },
    )
    save_gains(out, gains)
    return gains


def _checkpoint(ckpt: Path, out: Path, config: TuneConfig, options: dict, iterations: list, history: list, wall: float) -> None:
    state = {
        "config": asdict(config), "options": options, "cma_version": cma.__version__,
        "iterations": iterations, "history": history, "wall_time_s": wall,
    }
    # Python's JSON writes inf (a diverging velocity candidate) as Infinity and reads it back.
    atomic_write_checked(ckpt, CHECKPOINT_KIND, json.dumps(state, allow_nan=True).encode("utf-8"))
    write_csv(log_path(out), history)


def read_tune_checkpoint(ckpt: Path) -> dict:
    """A tuning checkpoint's content, checked; ``ValueError`` (one line) otherwise."""
    remedy = "start the tuning again without --resume (or with another --out)"
    data = read_checked(ckpt, CHECKPOINT_KIND, remedy)
    try:
        saved = json.loads(bytes(data))
        ok = (isinstance(saved, dict) and isinstance(saved.get("config"), dict) and isinstance(saved.get("options"), dict)
              and isinstance(saved.get("iterations"), list) and isinstance(saved.get("history"), list)
              and all(isinstance(r, dict) and isinstance(r.get("fitness"), list) and isinstance(r.get("candidates_sha256"), str)
                      for r in saved["iterations"])
              and len(saved["history"]) == len(saved["iterations"])
              and all(k in saved["config"] for k in RESULT_FIELDS) and isinstance(saved.get("wall_time_s"), (int, float)))
    except (UnicodeDecodeError, json.JSONDecodeError):
        ok = False
    if not ok:
        raise ValueError(f"{ckpt} does not hold a tuning checkpoint of this quadrl (its checksum matches, its content does not); {remedy}")
    return saved


def replay(es, iterations: list[dict], ckpt: Path, cma_version: str | None) -> list[dict]:
    """Bring a fresh strategy to where the checkpointed run was: ask, check the population
    against its recorded hash, tell the recorded fitnesses. Returns the records."""
    for k, record in enumerate(iterations, 1):
        xs = es.ask()
        if candidates_sha256(xs) != record["candidates_sha256"] or len(record["fitness"]) != len(xs):
            raise ValueError(f"--resume: replaying iteration {k} of {ckpt} gives other candidates than the run recorded "
                             f"(pycma {cma.__version__} here, {cma_version} when it was written); start again without --resume")
        es.tell(xs, [float(f) for f in record["fitness"]])
    return list(iterations)
