"""Speed of the CMA-ES tuning: seconds per iteration and candidate-vehicle-steps per second.

Runs a few iterations of the paper's tuning (pycma's default population, 100 vehicles) for the
pose and the velocity PID with 1 and with all worker processes, in one run, and extrapolates
to the paper's 1000 iterations.

    .venv/bin/python benchmarks/tune_throughput.py [--iterations 5]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from quadrl.tune.cmaes import TuneConfig, tune
from quadrl.tune.fitness import POSE_STEPS, velocity_schedule


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--controllers", nargs="+", default=["pose-pid", "velocity-pid"])
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    print(f"cores: {cores}")
    print("| controller | workers | s / iteration | candidate-vehicle-steps / s | 1000 iterations (min) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for controller in args.controllers:
            steps = POSE_STEPS if controller == "pose-pid" else len(velocity_schedule(1 / 40)[1])
            for workers in sorted({1, cores}):
                config = TuneConfig(controller, iterations=args.iterations, seed=1, workers=workers, checkpoint_every=args.iterations)
                start = time.perf_counter()
                gains = tune(config, Path(tmp) / f"{controller}-{workers}.json", progress=False)
                per_iteration = (time.perf_counter() - start) / args.iterations
                popsize = gains.provenance["popsize"]
                rate = popsize * config.vehicles * steps / per_iteration
                print(f"| {controller} | {workers} | {per_iteration:.3f} | {rate:,.0f} | {1000 * per_iteration / 60:.1f} |")


if __name__ == "__main__":
    main()
