"""Throughput of the fast simulator against the reference integrator.

Vehicle control steps per second of ``Simulator.step`` (40 Hz control step, default substep) at
several batch sizes, and control steps per second of ``ReferenceSimulator`` (SciPy VODE BDF at its
default tolerances, one vehicle), on training-set vehicles near hover.

    .venv/bin/python benchmarks/sim_throughput.py [--quick] [--batches 1 64 1024 8192]

Prints the machine, a markdown table and, as the last line, ``ratio_vs_reference_at_1024: X``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numba
import numpy as np

from quadrl.sim import DEFAULT_SUBSTEP_S, HOVER_RPM_FIXED, ReferenceSimulator, Simulator, sample_vehicles

CONTROL_DT = 1.0 / 40.0
NOISE = 0.01  # normalized half-width of the command noise around each vehicle's hover speed
N_COMMANDS = 64  # precomputed command arrays, cycled


def _commands(vehicles, rng) -> list[np.ndarray]:
    hover = vehicles.hover_rpm[:, None]
    return [np.ascontiguousarray(hover + HOVER_RPM_FIXED * rng.uniform(-NOISE, NOISE, (len(vehicles), 4))) for _ in range(N_COMMANDS)]


def _fresh_sim(vehicles, rng) -> Simulator:
    sim = Simulator(vehicles, CONTROL_DT)
    n = len(vehicles)
    sim.reset(position=rng.uniform(-1, 1, (n, 3)), euler=rng.uniform(-0.05, 0.05, (n, 3)))
    return sim


def _run(sim: Simulator, commands: list[np.ndarray], calls: int) -> float:
    start = time.perf_counter()
    for k in range(calls):
        sim.step(commands[k % N_COMMANDS])
    return time.perf_counter() - start


def bench_fast(batch: int, repeats: int, target_s: float, seed: int) -> float:
    """Median control steps (calls) per second at this batch size."""
    rng = np.random.default_rng(seed)
    vehicles = sample_vehicles("training", batch, rng)
    commands = _commands(vehicles, rng)
    # Warm up (numba dispatch, caches) and calibrate the number of calls per repeat.
    sim = _fresh_sim(vehicles, rng)
    _run(sim, commands, 10)
    calls = 10
    while True:
        elapsed = _run(_fresh_sim(vehicles, rng), commands, calls)
        if elapsed >= 0.2 * target_s:
            break
        calls *= 4
    calls = max(1, int(calls * target_s / elapsed))
    rates = []
    for _ in range(repeats):
        sim = _fresh_sim(vehicles, rng)  # near hover again: outside the timing
        rates.append(calls / _run(sim, commands, calls))
        assert np.isfinite(sim.state).all()
    return statistics.median(rates)


def bench_reference(steps: int, repeats: int, seed: int) -> float:
    """Median control steps per second of the reference integrator, one vehicle."""
    rng = np.random.default_rng(seed)
    vehicle = sample_vehicles("training", 1, rng)
    commands = [c[0] for c in _commands(vehicle, rng)]
    ref = ReferenceSimulator(vehicle, CONTROL_DT)  # VODE's default rtol 1e-6
    ref.reset(np.zeros(3))
    for k in range(10):  # warm up (SciPy's first calls)
        ref.step(commands[k])
    rates = []
    for _ in range(repeats):
        ref.reset(rng.uniform(-1, 1, 3), rng.uniform(-0.05, 0.05, 3))
        start = time.perf_counter()
        for k in range(steps):
            ref.step(commands[k % N_COMMANDS])
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates)


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 8192])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--target-s", type=float, default=0.3, help="duration of one timed repeat (s)")
    parser.add_argument("--reference-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="short run: 3 repeats of 0.05 s, 40 reference steps")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.target_s, args.reference_steps = 3, 0.05, 40
    if 1024 not in args.batches:
        args.batches.append(1024)

    print(f"machine: {_cpu_name()} ({platform.machine()}), nproc {os.cpu_count()} ({platform.system()} {platform.release()})")
    print(f"python {platform.python_version()}, numba {numba.__version__}, numpy {np.__version__}")
    substeps = Simulator(sample_vehicles("fixed", 1, np.random.default_rng(0)), CONTROL_DT).n_substeps
    print(f"control step {CONTROL_DT:.4g} s, RK4 substep {DEFAULT_SUBSTEP_S:.4g} s ({substeps} per step); "
          f"{args.repeats} repeats of ~{args.target_s} s, median")
    print()

    ref_rate = bench_reference(args.reference_steps, max(1, args.repeats // 2 + 1), args.seed)
    rows = []
    for batch in args.batches:
        calls = bench_fast(batch, args.repeats, args.target_s, args.seed)
        rows.append((batch, calls * batch, calls))

    print("| batch | vehicle-steps/s | calls/s | ratio vs reference |")
    print("|---:|---:|---:|---:|")
    print(f"| reference (VODE, 1 vehicle) | {ref_rate:,.0f} | {ref_rate:,.0f} | 1.0 |")
    for batch, vsteps, calls in rows:
        print(f"| {batch} | {vsteps:,.0f} | {calls:,.1f} | {vsteps / ref_rate:,.1f} |")
    at_1024 = next(v for b, v, _ in rows if b == 1024) / ref_rate
    print()
    print(f"ratio_vs_reference_at_1024: {at_1024:.1f}")


if __name__ == "__main__":
    main()
