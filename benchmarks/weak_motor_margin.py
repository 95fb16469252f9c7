"""Success with one weak motor by the lift the vehicle has left when flown level, from the
``tests.csv`` of ``quadrl evaluate --task payload --disturbance motor_fault=F ...`` runs
(docs/adaptive.md, round 14).

With motor ``k`` at efficiency ``f`` (thrust and yaw torque both scaled by ``f``), the roll and
pitch balance asks its opposite motor for the same thrust, and the yaw balance the other pair for
as much as those two: at most ``4 f`` motors' worth of lift at the cap. The *level margin* is that
lift over the loaded weight (the course's payload, mass x 1.3): below 1 no controller can hold
its height, attitude and yaw together. Each test's vehicle comes from its row (d, r, L, m).

    .venv/bin/python benchmarks/weak_motor_margin.py --efficiency 0.4 tests.csv [tests.csv ...]
"""

from __future__ import annotations

import argparse
import csv

import numpy as np

from quadrl.envs.tasks import PayloadCourseTask
from quadrl.sim.vehicle import GRAVITY, MAX_RPM, Vehicles

BINS = (0.0, 1.0, 1.2, 1.5, np.inf)
"""Level margins the tests are grouped by [chosen: infeasible, tight, some headroom, ample]."""


def level_margins(rows: list[dict], efficiency: float) -> np.ndarray:
    """``4 f`` motors' lift at 10646 RPM over the loaded weight, per test row."""
    value = lambda key: np.array([float(r[key]) for r in rows])
    v = Vehicles(value("d"), value("r"), value("L"), value("m"))
    lift = 4.0 * efficiency * v.thrust_coeff * MAX_RPM**2
    return lift / (v.m * PayloadCourseTask.PAYLOAD_MASS_FACTOR * GRAVITY)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tests", nargs="+", help="tests.csv files of `quadrl evaluate --task payload` runs")
    parser.add_argument("--efficiency", type=float, required=True, help="the weak motor's efficiency the runs flew with, in (0, 1]")
    args = parser.parse_args()
    if not 0.0 < args.efficiency <= 1.0:
        parser.error(f"--efficiency {args.efficiency!r} must be in (0, 1]")
    header = "level margin".ljust(14) + "".join(f"{path[-40:]:>42}" for path in args.tests)
    print(header)
    columns = []
    for path in args.tests:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        margin = level_margins(rows, args.efficiency)
        success = np.array([r["success"] == "True" for r in rows])
        columns.append((margin, success))
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        cells = []
        for margin, success in columns:
            inside = (margin >= lo) & (margin < hi)
            cells.append(f"{success[inside].mean() * 100:.0f}% of {inside.sum()}" if inside.any() else "-")
        print(f"[{lo:g}, {hi:g})".ljust(14) + "".join(f"{c:>42}" for c in cells))


if __name__ == "__main__":
    main()
