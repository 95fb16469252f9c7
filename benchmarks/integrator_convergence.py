"""Convergence of the fast RK4 integrator to the reference (SPEC 1: the substep is chosen by this
test). For each scenario, 20 training-set vehicles under random per-step commands around their
hover speed are flown by the reference (SciPy VODE BDF on the paper's Euler-angle equations, tight
tolerances rtol 1e-11, atol 1e-12) and by the fast integrator at several substeps; the table gives
the largest position and attitude error over all vehicles and steps. VODE at its default rtol 1e-6
is listed for context.

    .venv/bin/python benchmarks/integrator_convergence.py [--seeds 0 1] [--vehicles 20]
"""

from __future__ import annotations

import argparse
import time

from quadrl.sim import DEFAULT_SUBSTEP_S
from quadrl.sim.simulator import substeps_for
from quadrl.sim.validation import fly_fast, fly_reference, max_errors, random_scenario

CONTROL_DT = 1.0 / 40.0
SUBSTEPS_S = [1 / 40, 1 / 80, 1 / 120, 1 / 200, 1 / 400, 1 / 800]
SCENARIOS = [
    # (name, command spread, duration s)
    ("spread 0.1 over 2 s (the test's)", 0.1, 2.0),
    ("spread 0.4 over 1 s (aggressive)", 0.4, 1.0),
]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--vehicles", type=int, default=20)
    args = parser.parse_args(argv)

    print(f"control step {CONTROL_DT:.4g} s (40 Hz); default substep {DEFAULT_SUBSTEP_S:.4g} s; "
          f"{args.vehicles} vehicles per scenario; errors are maxima over vehicles and steps")
    for seed in args.seeds:
        for name, spread, duration in SCENARIOS:
            scenario = random_scenario(args.vehicles, duration, CONTROL_DT, seed, spread=spread)
            t0 = time.perf_counter()
            reference = fly_reference(scenario)
            t_ref = time.perf_counter() - t0
            print()
            print(f"### seed {seed}, {name}: reference (rtol 1e-11) took {t_ref:.1f} s")
            print()
            print("| integrator | max substep (s) | substeps per 40 Hz step | max position error (m) | max attitude error (rad) |")
            print("|---|---:|---:|---:|---:|")
            for h in SUBSTEPS_S:
                pos, att = max_errors(fly_fast(scenario, h), reference)
                mark = " (default)" if abs(h - DEFAULT_SUBSTEP_S) < 1e-12 else ""
                print(f"| RK4{mark} | 1/{round(1 / h)} = {h:.4g} | {substeps_for(CONTROL_DT, h)} | {pos:.2e} | {att:.2e} |")
            pos, att = max_errors(fly_reference(scenario, rtol=1e-6), reference)
            print(f"| VODE BDF, rtol 1e-6 (its default) | adaptive | - | {pos:.2e} | {att:.2e} |")


if __name__ == "__main__":
    main()
