"""Several independent training runs, spread over processes (``local``) or a Ray cluster
(``ray``). The paper's selection among them (the run with the best payload-course success)
flies the learned controllers through the protocol, so it lives above both:
:func:`quadrl.pipeline.selection.select_best`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from quadrl.io import process_pool
from quadrl.parallel import available_cores
from quadrl.rl.train import CHECKPOINT, POLICY, TrainConfig, train

BACKENDS = ("local", "ray")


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
