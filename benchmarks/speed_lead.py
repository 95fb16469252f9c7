"""Is the adaptive controller's cruise its choice? Fly it with a *lead* on what it reads: the
position error scaled by K (then clipped to the course's 1 m again) and, beyond R m from the
target, the body velocity scaled toward C (linearly from 1 at R to C at the 1 m clip), so that
the network believes itself farther and slower than it is and flies harder (docs/adaptive.md,
round 22). Near the target (within R, and K = 1) it reads the truth, so precision is its own.
A benchmark, not a controller: the lead is applied outside the network on the observation the
shipped file is flown with (integral, window, mirror and allocation as the file asks).

    .venv/bin/python benchmarks/speed_lead.py --leads 1,1,1 1.5,0.6,0.5 [--task payload]
        [--vehicles agile-payload] [--seed 1] [--tests 64] [--stress OUT | --trajectories OUT]

Each ``--leads`` entry is ``K,C,R``; ``1,1,1`` is the file as shipped. Prints the success and the
mean completion time (payload) or final errors (waypoint) and the three legs' means. With
``--stress OUT`` it runs instead ``quadrl stress --controllers adaptive`` at ``--seed`` for each
lead, in this process (one core), into ``OUT/K_C_R/`` (compare with ``python -m
quadrl.eval.separation OUT/K_C_R/stress.csv --peers-from`` the paper controllers' run at that seed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from quadrl.controllers.learned import LearnedController
from quadrl.envs.observation import BODY_VEL, E_POS

CLIP_M = 1.0
"""The course's clip of the observed error [paper 4.2]; the lead's ramp ends there."""


def led(obs: np.ndarray, gain: float, scale: float, near: float) -> np.ndarray:
    """``obs`` ``(N, 12)`` as the lead shows it: the velocity scaled by ``1 - t (1 - scale)``, ``t``
    rising from 0 at ``near`` m to 1 at the clip, then the error times ``gain`` clipped to 1 m.
    A step that changes nothing (``scale`` or ``gain`` 1) is left out, so no lead is the file's flight."""
    out = np.array(obs, dtype=np.float64)
    if scale != 1.0:
        distance = np.linalg.norm(out[:, E_POS], axis=1)
        t = np.clip((distance - near) / max(CLIP_M - near, 1e-9), 0.0, 1.0)
        out[:, BODY_VEL] *= (1.0 - t * (1.0 - scale))[:, None]
    if gain != 1.0:
        error = out[:, E_POS] * gain
        norm = np.linalg.norm(error, axis=1)
        out[:, E_POS] = error * np.where(norm > CLIP_M, CLIP_M / np.maximum(norm, 1e-12), 1.0)[:, None]
    return out


def with_lead(gain: float, scale: float, near: float) -> None:
    """Every learned controller of this process flown through :func:`led` (the stress suite loads
    its controllers by name, so the lead goes on the class); no lead: the class as it is."""
    plain = getattr(LearnedController, "_unled_act", LearnedController.act)
    LearnedController._unled_act = plain
    if gain == 1.0 and scale == 1.0:
        LearnedController.act = plain
        return

    def act(self, obs, targets):
        return plain(self, led(obs, gain, scale, near), targets)

    LearnedController.act = act


def parse_lead(text: str) -> tuple[float, float, float]:
    try:
        gain, scale, near = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--leads {text!r}: give K,C,R, three numbers") from None
    if not (0.5 <= gain <= 4.0 and 0.1 <= scale <= 1.0 and 0.0 <= near <= CLIP_M):
        raise argparse.ArgumentTypeError(f"--leads {text!r}: K in [0.5, 4], C in [0.1, 1], R in [0, 1]")
    return gain, scale, near


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--leads", type=parse_lead, nargs="+", default=[(1.0, 1.0, 1.0), (1.5, 0.6, 0.5)])
    parser.add_argument("--task", choices=("payload", "waypoint"), default="payload")
    parser.add_argument("--vehicles", default=None, help="vehicle set (default: the task's experiment set)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--tests", type=int, default=64)
    parser.add_argument("--stress", type=Path, default=None, help="run the stress suite into this folder instead")
    parser.add_argument("--trajectories", type=Path, default=None,
                        help="write each lead's flights to this folder (K_C_R.npz, for benchmarks/course_legs.py)")
    args = parser.parse_args()

    from quadrl import controllers
    from quadrl.eval.protocol import EvaluationConfig, evaluate
    from quadrl.eval.stress import StressConfig, stress
    from quadrl.eval.trajectories import write_trajectories

    for gain, scale, near in args.leads:
        with_lead(gain, scale, near)
        label = f"K {gain:g}, C {scale:g}, R {near:.2g}"
        if args.stress is not None:
            out = args.stress / f"{gain:g}_{scale:g}_{near:.2g}"
            meta = stress(StressConfig(controllers=("adaptive",), seed=args.seed), out, workers=1, progress=False)
            print(f"{label}: {out}/stress.csv ({meta['wall_time_s'] / 60:.1f} min)", flush=True)
            continue
        config = EvaluationConfig(task=args.task, vehicles=args.vehicles, seed=args.seed, successes=args.tests, max_tests=args.tests,
                                  record_trajectories=args.trajectories is not None)
        result = evaluate(controllers.load("adaptive"), config, progress=False)
        if args.trajectories is not None:
            write_trajectories(args.trajectories / f"{gain:g}_{scale:g}_{near:.2g}.npz", result.trajectories)
        s = result.summary
        legs = " / ".join(f"{v:.2f}" for v in s.get("legs_mean_s", {}).values())
        figure = (f"{s['completion_time_mean']:.2f} s (legs {legs} s)" if args.task == "payload"
                  else f"{s['horizontal_error_mean']:.4f} / {s['vertical_error_mean']:.4f} m")
        print(f"{label}: {s['success_rate']:.1%} {figure}", flush=True)


if __name__ == "__main__":
    main()
