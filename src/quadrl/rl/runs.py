"""Several independent training runs, spread over processes (``local``) or a Ray cluster
(``ray``), then the paper's selection: the run with the best payload-course success on a
selection set of vehicles, reported on a separate set [paper 5, SPEC 7].
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from quadrl.io import process_pool, write_json
from quadrl.parallel import available_cores
from quadrl.rl.train import CHECKPOINT, POLICY, TrainConfig, train

BACKENDS = ("local", "ray")
SELECTION_SEED = 7_000
"""Seed of the selection set of payload-course vehicles [chosen]."""
REPORT_SEED = 8_000
"""Seed of the separate set the selected run is reported on [chosen]."""


def threads_per_run(side_by_side: int, cores: int | None = None) -> int:
    """Torch threads of each of ``side_by_side`` runs sharing ``cores`` (None: this process'
    :func:`~quadrl.parallel.available_cores`): ``max(1, cores // side_by_side)``, so that
    together they never ask for more threads than there are cores."""
    cores = available_cores() if cores is None else cores
    return max(1, cores // max(1, side_by_side))


def _train_one(args) -> str:
    config, out, resume, device, threads = args
    train(config, out, resume=resume and (Path(out) / CHECKPOINT).exists(), progress=False, device=device, threads=threads)
    return str(Path(out) / POLICY)


def run_all(config: TrainConfig, runs: int, out: str | Path, *, backend: str = "local", resume: bool = False,
            workers: int = 0, device: str | None = None) -> list[str]:
    """Train ``runs`` runs with seeds ``config.seed + k`` into ``out/run-k``; returns their
    policy files. ``resume`` continues each run from its checkpoint where it has one. Local:
    ``workers`` processes (0: one per core, at most ``runs``) of :func:`threads_per_run`
    threads each; Ray: one CPU and one thread per task."""
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r} must be one of {BACKENDS}")
    if runs < 1:
        raise ValueError(f"runs = {runs!r} must be >= 1")
    out = Path(out)

    def jobs(threads: int) -> list[tuple]:
        return [(replace(config, seed=config.seed + k), str(out / f"run-{k}"), resume, device, threads) for k in range(runs)]

    if backend == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(num_cpus=workers or None, include_dashboard=False, log_to_driver=False)
        task = ray.remote(num_cpus=1)(_train_one)
        return ray.get([task.remote(job) for job in jobs(1)])  # num_cpus=1: one thread each
    n = workers or min(runs, available_cores())
    if n == 1:
        return [_train_one(job) for job in jobs(threads_per_run(1))]
    with process_pool(n) as pool:  # its workers end with this process, however it ends
        return list(pool.map(_train_one, jobs(threads_per_run(n))))


def best_run(success_rates: list[float], completion_times: list[float]) -> int:
    """The paper's rule, the best success rate; a tie goes to the shorter mean completion time
    (``inf`` where a run never succeeded), then to the first run."""
    return max(range(len(success_rates)), key=lambda k: (success_rates[k], -completion_times[k], -k))


def select_best(controller: str, policies: list[str], *, tests: int = 100, out: str | Path | None = None) -> dict:
    """Fly each policy on the same ``tests`` payload-course vehicles (selection set), keep the
    best (highest success rate; ties to the shorter mean completion time), and report it on
    ``tests`` other vehicles. Returns (and writes) the selection summary."""
    from quadrl.controllers.learned import LearnedController
    from quadrl.eval.protocol import EvaluationConfig, evaluate

    scores, times = [], []
    for path in policies:
        result = evaluate(LearnedController(controller, path), EvaluationConfig(task="payload", successes=tests, max_tests=tests, seed=SELECTION_SEED), progress=False)
        scores.append(result.summary["success_rate"])
        completion = result.summary["completion_time_mean"]
        times.append(completion if completion == completion else float("inf"))  # NaN: no success at all
    best = best_run(scores, times)
    report = evaluate(LearnedController(controller, policies[best]), EvaluationConfig(task="payload", successes=tests, max_tests=tests, seed=REPORT_SEED), progress=False)
    summary = {
        "controller": controller, "policies": policies, "selection_success_rate": scores,
        "selection_completion_time": times, "selected": best,
        "selected_policy": policies[best], "selection_seed": SELECTION_SEED, "report_seed": REPORT_SEED,
        "report_success_rate": report.summary["success_rate"], "report": report.summary,
    }
    if out is not None:
        write_json(Path(out) / "selection.json", summary)
    return summary
