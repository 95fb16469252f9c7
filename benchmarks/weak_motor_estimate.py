"""How a policy file flies one weak motor with its motor allocation, and where the estimate is
meanwhile: for each file, the payload course (the paper's noise and motor delay, one motor at
``--fault``, tests ``0 .. --tests - 1`` at ``--seed``) flown as the file asks, and printed

* the outcome (successes, and the failures by kind);
* the median over the tests still flying of the lowest efficiency estimate
  (``LearnedController.allocation.estimate``) after 1, 2, 3 and 5 s;
* for the tests that time out: the median of their distance to the target over their last 10 s
  (the 5th and 95th percentile) and of the body yaw rate ``|r|``, so that a vehicle that wanders
  near the waypoint can be told from one that spins (docs/adaptive.md, round 23).

Works for any file with a ``motor_allocation`` (also one trained with ``allocation_input``, which
``benchmarks/weak_motor_oracle.py`` cannot fly without its allocation).

    .venv/bin/python benchmarks/weak_motor_estimate.py [POLICY ...] [--fault 0.3] [--tests 50] [--seed 0]

No POLICY: the shipped adaptive file. About 20 s a file on one core.
"""

from __future__ import annotations

import argparse

import numpy as np

from quadrl.controllers.learned import LearnedController, shipped_policy_path
from quadrl.envs.effects import PAPER_DISTURBANCES
from quadrl.envs.observation import BODY_RATES, E_POS
from quadrl.eval.protocol import EvaluationConfig, fly_batch

TIMES_S = (1.0, 2.0, 3.0, 5.0)
"""When the estimate is read [chosen: the first second a weak motor is lost in, then until it settles]."""
TAIL_S = 10.0
"""The last seconds of a timed-out flight its wandering is measured over [chosen: of the 12.5 s a leg may take]."""


class Recorded:
    """A learned controller flown as it is, its observations and allocation estimates kept per step."""

    def __init__(self, inner: LearnedController):
        if inner.allocation_settings is None:
            raise ValueError("the policy file flies no motor allocation (motor_allocation); there is no estimate to follow")
        self.inner, self.name = inner, inner.name
        self.obs, self.estimates = [], []
        self.dt = None

    def reset(self, n: int, dt: float) -> None:
        self.inner.reset(n, dt)
        self.dt = dt

    def act(self, obs, targets):
        action = self.inner.act(obs, targets)
        self.obs.append(np.array(obs, np.float64))
        self.estimates.append(self.inner.allocation.estimate.copy())
        return action


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="*", help="policy files (default: the shipped adaptive file)")
    parser.add_argument("--fault", type=float, default=0.3, help="the weak motor's efficiency")
    parser.add_argument("--tests", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    config = EvaluationConfig(task="payload", disturbances={**PAPER_DISTURBANCES, "motor_fault": args.fault}, successes=args.tests,
                              max_tests=args.tests, seed=args.seed)
    for path in args.policies or [str(shipped_policy_path("adaptive"))]:
        flown = Recorded(LearnedController("adaptive", path))
        rows, _ = fly_batch(flown, config, 0, args.tests)
        obs, estimates = np.stack(flown.obs), np.stack(flown.estimates)  # (T, N, 12), (T, N, 4)
        dt = flown.dt
        steps = np.array([int(round(r["duration"] / dt)) for r in rows])
        failures = {}
        for r in rows:
            if not r["success"]:
                failures[r["failure"]] = failures.get(r["failure"], 0) + 1
        print(f"{path}: motor at {args.fault:g}, seed {args.seed}: {sum(r['success'] for r in rows)} of {len(rows)} "
              f"successful; failures " + ", ".join(f"{k} {v}" for k, v in sorted(failures.items())))
        lowest = estimates.min(axis=2)
        read = []
        for t in TIMES_S:
            k = int(round(t / dt))
            flying = steps > k
            read.append(f"{t:g} s {np.median(lowest[k, flying]):.2f} ({flying.sum()} flying)" if flying.any() else f"{t:g} s -")
        print("  lowest estimate, median: " + "; ".join(read))
        timed_out = [i for i, r in enumerate(rows) if r["failure"] == "timeout"]
        if timed_out:
            tail = int(round(TAIL_S / dt))
            distance = [np.linalg.norm(obs[max(0, steps[i] - tail):steps[i], i, E_POS], axis=1) for i in timed_out]
            yaw_rate = [np.abs(obs[max(0, steps[i] - tail):steps[i], i, BODY_RATES][:, 2]) for i in timed_out]
            print(f"  {len(timed_out)} timed out; over their last {TAIL_S:g} s, medians: distance to the target "
                  f"{np.median([np.percentile(d, 5) for d in distance]):.2f}-{np.median([np.percentile(d, 95) for d in distance]):.2f} m "
                  f"(5th-95th percentile), |yaw rate| {np.median([np.median(r) for r in yaw_rate]):.3f} rad/s")


if __name__ == "__main__":
    main()
