"""How many of the adaptive controller's weak-motor training episodes a vehicle can hover in, under
a training config's lift check (docs/adaptive.md, round 19).

Draws the episodes of ``quadrl train --controller adaptive --adaptive-config CONFIG`` at full
difficulty (one reset of N vehicles per family, as training draws them) and reports, for the
episodes with a weak motor, the share whose loaded vehicle has a *hover margin* below 1, the lift
of four motors at the weak one's thrust at the episode's cap over the loaded weight
(:func:`quadrl.sim.vehicle.hover_motors`): in such an episode the vehicle cannot hover, and a
waypoint counts only with the attitude and yaw held. By bands of the weak motor's efficiency.

    .venv/bin/python benchmarks/fault_episode_margins.py CONFIG.json [--vehicles 4000] [--seed 1]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from quadrl.rl.adaptive import AdaptiveConfig, RandomizedVectorEnv
from quadrl.sim.vehicle import GRAVITY, hover_motors

BANDS = ((0.3, 0.5), (0.5, 0.7), (0.7, 0.9), (0.9, 1.0))
"""Efficiency bands of the weak motor the shares are given by [chosen: the training range's default, 0.3-1, in four]."""


def hover_margins(config: AdaptiveConfig, family: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The weak motor's efficiency and the hover margin of ``n`` freshly drawn episodes of ``family``."""
    hz = config.paper_hz if family == "paper" else config.agile_hz
    env = RandomizedVectorEnv(n, family, hz, config)
    env.seed_randomizer(seed)
    env.reset(seed=seed)
    core = env.core
    efficiency = core.effects["motor_fault"].values["efficiency"].copy()
    cap = core.effects["rpm_max"].values["rpm"]
    lift = hover_motors(efficiency) * core.vehicles.thrust_coeff * cap**2
    return efficiency, lift / (core.task.loaded_mass(core) * GRAVITY)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", help="an --adaptive-config JSON file")
    parser.add_argument("--vehicles", type=int, default=4000, help="episodes drawn per family (default 4000)")
    parser.add_argument("--seed", type=int, default=1, help="the draw's seed (default 1)")
    args = parser.parse_args()
    if args.vehicles < 10:
        parser.error(f"--vehicles {args.vehicles!r} must be at least 10")
    with open(args.config) as f:
        config = AdaptiveConfig.from_dict(json.load(f))
    for family in ("paper", "agile"):
        efficiency, margin = hover_margins(config, family, args.vehicles, args.seed)
        weak = efficiency < 1.0
        if not weak.any():
            print(f"{family}: no episode with a weak motor")
            continue
        bands = []
        for lo, hi in BANDS:
            inside = weak & (efficiency >= lo) & (efficiency < hi)
            bands.append(f"[{lo:g}, {hi:g}) {np.mean(margin[inside] < 1.0):.0%} of {inside.sum()}" if inside.any() else f"[{lo:g}, {hi:g}) -")
        print(f"{family}: {weak.mean():.0%} of the episodes with a weak motor; of those {np.mean(margin[weak] < 1.0):.1%} "
              f"cannot hover, {np.mean((margin[weak] >= 1.0) & (margin[weak] < 1.2)):.1%} at a margin of 1-1.2; "
              f"median efficiency {np.median(efficiency[weak]):.2f}; cannot hover by efficiency: " + ", ".join(bands))


if __name__ == "__main__":
    main()
