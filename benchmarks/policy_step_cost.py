"""Per-step cost of the learned controllers at batch 1 (one vehicle), PyTorch on one thread:
what a companion computer running quadrl pays per control step, and what the network alone
costs (the figure a flight-controller port starts from).

For each shipped learned controller (or ``--policy PATH`` of one): the median over ``--calls``
calls, each timed alone, of

- ``controller``: ``LearnedController.act`` as quadrl flies it (checks, position integral,
  the adaptive window, the 128-row inference block that makes results batch-independent);
- ``network``: the actor's deterministic forward pass on one row (``torch.no_grad``), with the
  input built as the controller builds it;
- ``allocation``, where the policy file flies the motor allocation: ``MotorAllocation.allocate``
  alone (numpy on four numbers).

    .venv/bin/python benchmarks/policy_step_cost.py [--calls 5000] [--controllers fully-learned adaptive]
        [--adaptive-policy PATH]   (another adaptive policy file than the shipped one)

The last line is ``adaptive_network_us_per_step: X``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def median_us(fn, calls: int) -> float:
    times = []
    for _ in range(calls):
        t0 = time.perf_counter_ns()
        fn()
        times.append(time.perf_counter_ns() - t0)
    return statistics.median(times) / 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--controllers", nargs="+", default=["fully-learned", "adaptive"])
    parser.add_argument("--adaptive-policy", default=None, help="policy file of the adaptive controller (default: the shipped one)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from quadrl import controllers
    from quadrl.controllers.base import Targets

    rng = np.random.default_rng(0)
    obs = (rng.normal(0.0, 0.1, (args.calls, 12))).astype(np.float32)
    targets = Targets(np.zeros((1, 3)), np.zeros(1), np.zeros(1, bool))
    result = {}
    for name in args.controllers:
        c = controllers.load(name, policy=args.adaptive_policy) if name == "adaptive" and args.adaptive_policy else controllers.load(name)
        c.reset(1, 1 / 40)
        k = iter(range(10**9))
        controller_us = median_us(lambda: c.act(obs[next(k) % args.calls][None], targets), args.calls)
        row = torch.from_numpy(np.asarray(c.inputs.rows(obs[:1]), dtype=np.float32))  # the row the controller builds
        with torch.no_grad():
            network_us = median_us(lambda: c.actor.deterministic(row), args.calls)
        width = row.shape[1]
        allocated = ""
        if getattr(c, "allocation", None) is not None:  # the file flies the motor allocation: what it adds alone
            action = np.zeros((1, 4), np.float32)
            allocation_us = median_us(lambda: c.allocation.allocate(action, obs[next(k) % args.calls][None]), args.calls)
            allocated = f"  allocation {allocation_us:5.1f} us/step"
        print(f"{name:14s} input {width:3d}  controller {controller_us:7.1f} us/step  network {network_us:6.1f} us/step{allocated}")
        result[name] = network_us
    if "adaptive" in result:
        print(f"adaptive_network_us_per_step: {result['adaptive']:.1f}")


if __name__ == "__main__":
    main()
