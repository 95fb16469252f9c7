"""The paper's experiments as one list of jobs: every controller on every experiment (SPEC 8's
protocol), and per controller a sweep of fresh vehicles for the success-rate maps.

Every controller flies the same test vehicles and start states in an experiment (test ``k`` is
seeded from ``(seed, k)``), so the controllers are compared on paired tests; the sweeps use
their own seed, so the maps are drawn from vehicles the tables did not use.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from quadrl import controllers
from quadrl.eval.protocol import EvaluationConfig, EvaluationResult, config_record, evaluate
from quadrl.eval.trajectories import TRAJECTORY_KEYS, read_trajectories, write_trajectories
from quadrl.io import write_csv, write_json

CONTROLLERS = ("fully-learned", "cascade", "pose-pid", "fixed", "adaptive")
"""The paper's in its order (``fixed`` is the benchmark trained on the fixed vehicle only), then
ours beyond it: ``adaptive``, the history-based policy for both vehicle families."""

LABELS = {"fully-learned": "fully learned", "cascade": "cascade", "pose-pid": "pose PID", "fixed": "fixed-vehicle SAC",
          "adaptive": "adaptive"}


@dataclass(frozen=True)
class Experiment:
    name: str
    task: str
    disturbances: bool
    title: str
    record_trajectories: bool = False


EXPERIMENTS = (
    Experiment("waypoint", "waypoint", False, "waypoint experiment", record_trajectories=True),
    Experiment("waypoint-disturbed", "waypoint", True, "waypoint experiment with disturbances"),
    Experiment("payload", "payload", True, "payload course (with disturbances)", record_trajectories=True),
    Experiment("payload-undisturbed", "payload", False, "payload course without disturbances"),
)
"""The paper's three (waypoint; payload with disturbances; waypoint with disturbances, which
the paper mentions but does not tabulate) and the undisturbed course its fixed-vehicle result
needs."""

MAP_EXPERIMENTS = ("waypoint", "payload")
"""The experiments the paper draws success-rate maps for."""

MAP_BATCH_SIZE = 1000
"""Vehicles a map sweep flies at once [chosen: a step's fixed Python cost is shared by the whole
sweep; measured on this 2-core CPU, one thread, a 1000-test payload sweep took 5.1 s against
8.1 s in batches of 128 for the fully-learned policy, 5.6 against 13.6 s for the pose PID]. The
results do not depend on it (tests/test_batch_determinism.py)."""

MAP_SEED_OFFSET = 1_000_003
"""Map sweeps use seed ``seed + MAP_SEED_OFFSET`` [chosen: far from any seed a user types]."""


@dataclass(frozen=True)
class ReproduceConfig:
    """The budget of ``quadrl reproduce``. The defaults are the paper's protocol."""

    seed: int = 0
    successes: int = 100
    """Successes per controller and experiment [paper 5]."""
    max_tests: int = 1000
    """Cap on tests per controller and experiment [chosen]."""
    map_tests: int = 1000
    """Tests per controller in each map sweep [chosen: ~10 tests under each window]."""
    batch_size: int = 128
    controllers: tuple[str, ...] = CONTROLLERS
    policies: dict = field(default_factory=dict)
    """Learned controller name -> policy file; absent names use the shipped policy."""
    pose_gains: str | None = None
    """Pose PID gains file or shipped name (``paper-pose``); None: the shipped tuned gains."""
    stress_tests: int = 50
    """Robustness section (SPEC 10): tests per controller, axis and level; 0 leaves it out."""

    def __post_init__(self):
        for name, lo in (("successes", 1), ("max_tests", 1), ("map_tests", 1), ("batch_size", 1), ("stress_tests", 0)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < lo:
                raise ValueError(f"{name} = {value!r} must be an integer >= {lo}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed = {self.seed!r} must be a non-negative integer")
        unknown = [c for c in self.controllers if c not in CONTROLLERS]
        if unknown or not self.controllers:
            raise ValueError(f"controllers = {list(self.controllers)!r}: choose one or more of {list(CONTROLLERS)}")
        if self.max_tests < self.successes:
            raise ValueError(f"max_tests = {self.max_tests} must be >= successes = {self.successes}")

    def load(self, name: str):
        """The controller ``name`` with this configuration's policies and gains."""
        if name == "pose-pid":
            return controllers.load(name, gains=self.pose_gains)
        return controllers.load(name, policy=self.policies.get(name))


@dataclass
class Results:
    """Everything the tables and figures are made of."""

    experiments: dict = field(default_factory=dict)
    """``(controller, experiment name) -> EvaluationResult``."""
    maps: dict = field(default_factory=dict)
    """``(controller, experiment name) -> EvaluationResult`` of the map sweeps."""

    def summary(self, controller: str, experiment: str) -> dict | None:
        result = self.experiments.get((controller, experiment))
        return None if result is None else result.summary


def _experiment_config(config: ReproduceConfig, experiment: Experiment) -> EvaluationConfig:
    return EvaluationConfig(task=experiment.task, disturbances=experiment.disturbances, successes=config.successes,
                            max_tests=config.max_tests, batch_size=config.batch_size, seed=config.seed,
                            record_trajectories=experiment.record_trajectories)


def _map_config(config: ReproduceConfig, experiment: Experiment) -> EvaluationConfig:
    return EvaluationConfig(task=experiment.task, disturbances=experiment.disturbances, successes=config.map_tests,
                            max_tests=config.map_tests, batch_size=max(config.batch_size, MAP_BATCH_SIZE),
                            seed=config.seed + MAP_SEED_OFFSET)


def fingerprint(config: ReproduceConfig, name: str) -> str:
    """What a controller's results depend on besides the protocol: its policy or gains file."""
    if name == "pose-pid":
        from quadrl.controllers.gains import shipped_gains_path
        from quadrl.controllers.pose_pid import DEFAULT_POSE_GAINS

        gains = config.pose_gains or DEFAULT_POSE_GAINS
        path = gains if str(gains).endswith(".json") else shipped_gains_path(gains)  # a file or a shipped name
    else:
        from quadrl.controllers.learned import shipped_policy_path

        path = config.policies.get(name) or shipped_policy_path(name)
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _parse(value: str):
    if value in ("True", "False"):
        return value == "True"
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


def _save(folder: Path, result: EvaluationResult) -> None:
    write_csv(folder / "tests.csv", result.rows)
    if result.trajectories:
        write_trajectories(folder / "trajectories.npz", result.trajectories)
    write_json(folder / "summary.json", result.summary)  # last: its presence marks the job done



def _load(folder: Path, controller: str, evaluation: EvaluationConfig, expected_fingerprint: str) -> EvaluationResult | None:
    """A finished job's result, if ``folder`` holds one made with the same protocol and files
    and none of them is damaged (:func:`damaged_job`)."""
    if not (folder / "summary.json").exists() or damaged_job(folder) is not None:
        return None
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    if summary.get("config") != json.loads(json.dumps(config_record(evaluation))) or summary.get("fingerprint") != expected_fingerprint:
        return None
    if "precise_successes" not in summary:  # written before the precise success existed: fly it again
        return None
    with open(folder / "tests.csv", newline="") as f:
        rows = [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]
    trajectories = []
    if evaluation.record_trajectories:
        trajectories = read_trajectories(folder / "trajectories.npz")
    return EvaluationResult(controller, evaluation, rows, summary, trajectories)


def damaged_job(folder: Path) -> str | None:
    """Why the finished job in ``folder`` (its ``summary.json`` present) must not be reused: a
    summary that is not JSON, a ``tests.csv`` missing, cut mid-row or holding other tests than
    the summary counts, a ``trajectories.npz`` that is missing, truncated or not one flight per
    test. None when every file is whole and agrees with the summary."""
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return "summary.json is not readable JSON"
    if not isinstance(summary, dict) or not isinstance(summary.get("tests"), int) or not isinstance(summary.get("successes"), int):
        return "summary.json lacks the test and success counts"
    try:
        raw = (folder / "tests.csv").read_bytes()
    except OSError:
        return "tests.csv is missing"
    if raw and not raw.endswith(b"\n"):
        return "tests.csv ends mid-row (cut off)"
    try:
        rows = list(csv.reader(io.StringIO(raw.decode("utf-8"))))
    except (UnicodeDecodeError, csv.Error):
        return "tests.csv is not readable CSV"
    header, rows = (rows[0], rows[1:]) if rows else ([], [])
    if any(len(row) != len(header) for row in rows):
        return "tests.csv has rows with a wrong number of fields"
    if len(rows) != summary["tests"]:
        return f"tests.csv has {len(rows)} tests, its summary.json says {summary['tests']}"
    column = {name: k for k, name in enumerate(header)}
    if not {"test", "success", "failure"} <= set(column):
        return "tests.csv lacks the test, success or failure column"
    if [row[column["test"]] for row in rows] != [str(k) for k in range(len(rows))]:
        return "tests.csv does not hold tests 0, 1, 2, ... in order"
    success = [row[column["success"]] == "True" for row in rows]
    if sum(success) != summary["successes"]:
        return f"tests.csv has {sum(success)} successes, its summary.json says {summary['successes']}"
    failures = summary.get("failures") or {}
    for label, count in failures.items():
        if sum(row[column["failure"]] == label for row in rows) != count:
            return f"tests.csv's {label!r} failures do not match its summary.json"
    recorded = (summary.get("config") or {}).get("record_trajectories")
    if recorded or (folder / "trajectories.npz").exists():
        try:
            with np.load(folder / "trajectories.npz") as data:
                arrays = {name: data[name] for name in data.files}  # reads every member: a cut or corrupt one raises
        except FileNotFoundError:
            return "trajectories.npz is missing"
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
            return "trajectories.npz is truncated or damaged"
        tests = arrays.get("test")
        flights = arrays.get("success")
        if tests is None or flights is None or tests.tolist() != list(range(len(rows))) or flights.astype(bool).tolist() != success:
            return "trajectories.npz does not hold one flight per test of tests.csv"
        if any(f"{key}_{k}" not in arrays for k in range(len(rows)) for key in TRAJECTORY_KEYS):
            return "trajectories.npz lacks some flights' arrays"
    return None


def _fly_job(config: ReproduceConfig, controller_name: str, experiment: Experiment, is_map: bool, folder: Path,
             fingerprint_: str, loaded: dict, on_tests=None) -> EvaluationResult:
    """Fly one job and write its files (``loaded``: the controllers this process has made)."""
    evaluation = (_map_config if is_map else _experiment_config)(config, experiment)
    if controller_name not in loaded:
        loaded[controller_name] = config.load(controller_name)
    result = evaluate(loaded[controller_name], evaluation, progress=False, on_tests=on_tests)
    result.summary.update(experiment=experiment.name, fingerprint=fingerprint_)
    _save(folder, result)
    return result


_worker_queue = None
_worker_controllers: dict = {}


def _init_worker(queue) -> None:
    # One core each: the workers together never ask for more cores than there are.
    global _worker_queue
    _worker_queue = queue
    import torch

    from quadrl.parallel import set_sim_threads

    torch.set_num_threads(1)
    set_sim_threads(1)


def _worker_job(index: int, config: ReproduceConfig, controller_name: str, experiment: Experiment, is_map: bool,
                folder: str, fingerprint_: str) -> EvaluationResult:
    queue = _worker_queue
    tell = None if queue is None else (lambda k: queue.put((index, k)))
    return _fly_job(config, controller_name, experiment, is_map, Path(folder), fingerprint_, _worker_controllers, tell)


def run_experiments(config: ReproduceConfig, out, *, progress: bool = True, resume: bool = False,
                    workers: int | None = None) -> Results:
    """Fly every job, writing ``out/experiments/CONTROLLER/EXPERIMENT/{tests.csv,summary.json}``
    (and ``trajectories.npz`` where recorded) and ``out/experiments/CONTROLLER/map-EXPERIMENT/...``
    as each finishes. ``resume`` reuses the jobs already done with the same protocol and the
    same policy or gains file, so an interrupted run picks up where it stopped.

    Jobs fly in ``workers`` processes (default: one per core, one thread each); every job is
    seeded alone, so the files are the same whatever the number of workers."""
    import multiprocessing
    import queue as queue_module
    from concurrent.futures import FIRST_COMPLETED, wait

    from quadrl.parallel import available_cores

    out = Path(out)
    by_name = {e.name: e for e in EXPERIMENTS}
    jobs = [(c, e, False) for c in config.controllers for e in EXPERIMENTS]
    jobs += [(c, by_name[name], True) for c in config.controllers for name in MAP_EXPERIMENTS]
    prints = {name: fingerprint(config, name) for name in config.controllers}
    evaluations = [(_map_config if is_map else _experiment_config)(config, experiment) for _, experiment, is_map in jobs]
    folders = [out / "experiments" / c / (f"map-{e.name}" if is_map else e.name) for c, e, is_map in jobs]
    # The bar counts tests, its total known up front: each experiment counts as its cap of
    # tests (a sweep flies exactly its count), and the bar jumps over what an experiment that
    # reached its successes early did not fly. Tests are counted as their flights end.
    bar = tqdm(total=sum(e.max_tests for e in evaluations), desc="reproduce", unit="test", disable=not progress, smoothing=0.05)
    done: dict[int, EvaluationResult] = {}
    for i, (controller_name, _, _) in enumerate(jobs):
        result = _load(folders[i], controller_name, evaluations[i], prints[controller_name]) if resume else None
        if result is not None:
            done[i] = result
            bar.update(evaluations[i].max_tests)
    todo = [i for i in range(len(jobs)) if i not in done]
    # Longest first (the sweeps, then the capped experiments), so no worker is left with a
    # long job at the end.
    todo.sort(key=lambda i: -evaluations[i].max_tests)
    n_workers = min(workers or available_cores(), len(todo))
    counted = {i: 0 for i in todo}

    def finished(i: int, result: EvaluationResult) -> None:
        done[i] = result
        bar.update(evaluations[i].max_tests - counted[i])  # what it did not fly, and what the queue has not told yet
        counted[i] = evaluations[i].max_tests

    if n_workers <= 1:
        loaded: dict = {}
        for i in todo:
            controller_name, experiment, is_map = jobs[i]
            bar.set_postfix_str(f"{controller_name} {'map ' if is_map else ''}{experiment.name}")

            def tick(k: int, i=i) -> None:
                counted[i] += k
                bar.update(k)

            finished(i, _fly_job(config, controller_name, experiment, is_map, folders[i], prints[controller_name], loaded, tick))
    elif todo:
        from quadrl.io import process_pool

        progress_queue = multiprocessing.get_context().Queue()
        with process_pool(n_workers, _init_worker, (progress_queue,)) as pool:
            futures = {pool.submit(_worker_job, i, config, *jobs[i], str(folders[i]), prints[jobs[i][0]]): i for i in todo}
            pending = set(futures)
            while pending:
                ended, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        i, k = progress_queue.get_nowait()
                    except queue_module.Empty:
                        break
                    if i not in done:  # a finished job's late count is in its top-up already
                        counted[i] += k
                        bar.update(k)
                for future in ended:
                    finished(futures[future], future.result())
                running = sorted({f"{jobs[futures[f]][0]} {'map ' if jobs[futures[f]][2] else ''}{jobs[futures[f]][1].name}"
                                  for f in pending if f.running()})
                bar.set_postfix_str(", ".join(running[:n_workers]), refresh=False)
    bar.close()
    results = Results()
    for i, (controller_name, experiment, is_map) in enumerate(jobs):  # in the jobs' order, whoever finished first
        (results.maps if is_map else results.experiments)[(controller_name, experiment.name)] = done[i]
    return results
