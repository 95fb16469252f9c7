"""What the environments add on top of the physics.

In one run: steps/s of the native vector environment (``quadrl/Waypoint-v0``, training mode, no
disturbances, NEXT_STEP autoreset) at N vehicles against the raw ``Simulator.step`` on the same
N vehicles, and steps/s of the single-vehicle environment (through ``gymnasium.make``, with its
checker wrappers, as a user gets it). Also the payload course with disturbances.

    .venv/bin/python benchmarks/env_throughput.py [--n 1024] [--seconds 2]

With l2f installed (PyPI ``l2f``, the RLtools C++ simulator RAPTOR was trained in; a long C++
build), also its vectorized step at the same N (100 Hz, float32, OpenMP over the cores), and the
vehicle-seconds each simulates per second of wall time, side by side.

The last lines are ``vector_env_fraction_of_simulator_at_N: X`` (target: >= 0.5) and, with l2f,
``vehicle_seconds_per_second_vs_l2f_at_N: X`` (our vector env over l2f; goal >= 1).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium
import numpy as np

import quadrl  # noqa: F401
from quadrl.sim import Simulator, sample_vehicles


def _rate(step, actions, seconds: float, repeats: int = 5) -> float:
    """Median calls per second over ``repeats`` timed runs of about ``seconds / repeats`` each."""
    for a in actions[:10]:
        step(a)
    calls = 20
    while True:
        t = time.perf_counter()
        for k in range(calls):
            step(actions[k % len(actions)])
        if time.perf_counter() - t > 0.05:
            break
        calls *= 2
    per_call = (time.perf_counter() - t) / calls
    calls = max(10, int(seconds / repeats / per_call))
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for k in range(calls):
            step(actions[k % len(actions)])
        rates.append(calls / (time.perf_counter() - t))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=1024, help="vehicles in the vector env")
    parser.add_argument("--seconds", type=float, default=2.0, help="time budget per measurement")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n = args.n
    actions = rng.uniform(-0.1, 0.1, (64, n, 4)).astype(np.float32)

    venv = gymnasium.make_vec("quadrl/Waypoint-v0", num_envs=n, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    vector_rate = _rate(venv.step, actions, args.seconds)

    sim = Simulator(sample_vehicles("training", n, rng), 1 / 20)
    sim.reset(position=np.zeros((n, 3)))
    rpm = 5323.0 * (1.0 + actions.astype(np.float64))
    sim_rate = _rate(sim.step, rpm, args.seconds)

    pvenv = gymnasium.make_vec("quadrl/PayloadCourse-v0", num_envs=n, vectorization_mode="vector_entry_point")
    pvenv.reset(seed=0)
    payload_rate = _rate(pvenv.step, actions, args.seconds)

    env = gymnasium.make("quadrl/Waypoint-v0")
    env.reset(seed=0)

    def single_step(a):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()

    single_rate = _rate(single_step, actions[:, 0], args.seconds)

    print("| what | steps/s | vehicle-steps/s |\n|---|---|---|")
    print(f"| raw Simulator.step, N={n}, 20 Hz | {sim_rate:,.0f} | {sim_rate * n:,.0f} |")
    print(f"| Waypoint-v0 vector env, N={n} | {vector_rate:,.0f} | {vector_rate * n:,.0f} |")
    print(f"| PayloadCourse-v0 vector env with disturbances, N={n} | {payload_rate:,.0f} | {payload_rate * n:,.0f} |")
    print(f"| Waypoint-v0 single env (gymnasium.make) | {single_rate:,.0f} | {single_rate:,.0f} |")
    print(f"vector_env_fraction_of_simulator_at_{n}: {vector_rate / sim_rate:.2f}")
    l2f = _l2f_rate(n, args.seconds)
    if l2f is not None:
        rate, dt = l2f
        ours = vector_rate * n / 20.0  # Waypoint-v0 training mode: 20 Hz
        theirs = rate * n * dt
        print(f"| vehicle-seconds per second: Waypoint-v0 vector env {ours:,.0f}; raw Simulator.step {sim_rate * n / 20.0:,.0f}; "
              f"l2f vector{n} step {theirs:,.0f} |")
        print(f"vehicle_seconds_per_second_vs_l2f_at_{n}: {ours / theirs:.2f}")


def _l2f_rate(n: int, seconds: float):
    """Steps/s and dt of l2f's vectorized simulator at ``n`` vehicles, or None without l2f."""
    try:
        import l2f
    except ImportError:
        print("(l2f not installed: pip install l2f for the side-by-side comparison)")
        return None
    vector = getattr(l2f, f"vector{n}", None)
    if vector is None:
        print(f"(l2f has no vector{n})")
        return None
    device, env, params = l2f.Device(), vector.VectorEnvironment(), vector.VectorParameters()
    state, next_state, rng = vector.VectorState(), vector.VectorState(), vector.VectorRng()
    vector.initialize_rng(device, rng, 0)
    vector.initialize_environment(device, env)
    vector.sample_initial_parameters(device, env, params, rng)
    vector.sample_initial_state(device, env, params, state, rng)
    actions = np.random.default_rng(0).uniform(-0.1, 0.1, (64, n, 4)).astype(np.float32)
    dts = []

    def step(a):
        dts.append(vector.step(device, env, params, state, a, next_state, rng))
        state.assign(next_state)

    rate = _rate(step, actions, seconds)
    return rate, float(np.mean(dts[-1]))


if __name__ == "__main__":
    main()
