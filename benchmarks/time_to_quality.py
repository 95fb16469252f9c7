"""Minutes of training to paper quality: train one run from scratch and, at fixed checkpoints,
fly its deterministic policy through the paper's experiments at seeds no preset was tuned on.

At every ``--every`` episodes the run pauses (its checkpoint written, as an interruption would),
the actor is flown through

- the waypoint experiment (40 Hz, 12.5 s, no disturbances; ``--tests`` vehicles): horizontal and
  vertical error over the last second and settling time of the successful flights, and
- the payload course (with the paper's noise and motor delay; ``--tests`` vehicles): success,

and the run resumes. The policy flies as ``quadrl evaluate`` flies it: with the position integral
(:mod:`quadrl.policy.integral`; ``--no-integral``: the network alone). Training
time is the run's own wall clock (checkpoint writes included,
evaluations and reloads not). The targets are issue 12's, at least the paper's figures:

    horizontal <= 0.022 m, vertical <= 0.016 m, settling <= 6.21 s, payload success >= 95%

Prints one row per checkpoint, then ``minutes_to_paper_quality: X`` (the training minutes of the
first checkpoint that meets every target; ``not reached`` otherwise), and writes the rows to
``OUT/time_to_quality.csv``. Quote it only from an otherwise idle machine: it is a timing.

    .venv/bin/python benchmarks/time_to_quality.py [--preset quick] [--every 50] [--seed 0] [--tests 100]
        [--eval-seed 3] [--no-integral] [--out results/time_to_quality]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `quadrl train` runs, before torch loads OpenMP

TARGETS = {"horizontal_error_mean": 0.022, "vertical_error_mean": 0.016, "settling_time_mean": 6.21}
"""Upper bounds on the waypoint experiment's figures [paper 5, SPEC 8: the fully learned row]."""
PAYLOAD_SUCCESS_TARGET = 0.95
"""Lower bound on payload-course success with disturbances [chosen: issue 12's target, above the paper's 65.8%]."""


def evaluate_actor(state, config, tests: int, seed: int, folder: Path, integral: bool) -> dict:
    """The waypoint and payload figures of the run's current deterministic actor."""
    from quadrl.controllers.learned import LearnedController
    from quadrl.eval.protocol import EvaluationConfig, evaluate
    from quadrl.policy.file import save_policy

    path = save_policy(folder / f"policy-ep{state.episodes}.safetensors", state.agent.actor, {
        "hidden": list(config.sac.hidden), "controller": config.controller, "preset": config.sac.preset,
        "seed": config.seed, "episodes": state.episodes, "wall_time_s": state.wall_time_s, "velocity_gains": None})
    controller = LearnedController(config.controller, path, integral=integral)
    waypoint = evaluate(controller, EvaluationConfig(task="waypoint", successes=tests, max_tests=tests, seed=seed),
                        progress=False).summary
    payload = evaluate(controller, EvaluationConfig(task="payload", successes=tests, max_tests=tests, seed=seed),
                       progress=False).summary
    row = {"episode": state.episodes, "train_minutes": state.wall_time_s / 60.0,
           "waypoint_success": waypoint["success_rate"], "payload_success": payload["success_rate"],
           **{k: waypoint[k] for k in TARGETS}}
    row["paper_quality"] = bool(all(row[k] <= bound for k, bound in TARGETS.items())
                                and row["payload_success"] >= PAYLOAD_SUCCESS_TARGET)
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="quick", help="SAC preset (default %(default)s)")
    parser.add_argument("--no-integral", action="store_true", help="fly the network alone (the paper's), not with the position integral")
    parser.add_argument("--controller", default="fully-learned", choices=("fully-learned", "fixed"))
    parser.add_argument("--episodes", type=int, default=None, help="episodes in all (default: the preset's)")
    parser.add_argument("--every", type=int, default=50, help="episodes between evaluations (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="training seed (default %(default)s)")
    parser.add_argument("--tests", type=int, default=100, help="vehicles per experiment per checkpoint (default %(default)s)")
    parser.add_argument("--eval-seed", type=int, default=3, help="seed of the test vehicles (default %(default)s; "
                        "the integral's constants were chosen at 2027)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads of the run (default: every core)")
    parser.add_argument("--out", default="results/time_to_quality")
    parser.add_argument("--keep-going", action="store_true", help="train to the end even after paper quality")
    args = parser.parse_args(argv)
    if args.every < 1 or args.tests < 1:
        parser.error("--every and --tests must be >= 1")

    from quadrl.io import write_csv
    from quadrl.rl.sac import preset
    from quadrl.rl.train import TrainConfig, train

    overrides = {} if args.episodes is None else {"episodes": args.episodes}
    config = TrainConfig(controller=args.controller, sac=preset(args.preset, **overrides), seed=args.seed,
                         checkpoint_every=args.every)
    flown = "network alone" if args.no_integral else "with the position integral"
    out = Path(args.out) / f"{args.controller}-{args.preset}-seed{args.seed}" / ("static" if args.no_integral else "integral")
    out.mkdir(parents=True, exist_ok=True)
    print(f"# {args.controller}, preset {args.preset}, seed {args.seed}, flown {flown}; "
          f"load average {os.getloadavg()[0]:.2f}", flush=True)
    print(f"{'episode':>7} {'train_min':>9} {'horiz_m':>8} {'vert_m':>8} {'settle_s':>8} {'waypoint':>8} {'payload':>8}", flush=True)
    rows: list[dict] = []
    reached = None
    stop = args.every
    resume = (out / "checkpoint.ckpt").exists()
    started = time.perf_counter()
    while True:
        state = train(config, out, resume=resume, progress=False, stop_after_episodes=stop, threads=args.threads)
        resume = True
        row = evaluate_actor(state, config, args.tests, args.eval_seed, out, not args.no_integral)
        rows.append(row)
        write_csv(out / "time_to_quality.csv", rows)
        print(f"{row['episode']:7d} {row['train_minutes']:9.2f} {row['horizontal_error_mean']:8.4f} {row['vertical_error_mean']:8.4f} "
              f"{row['settling_time_mean']:8.2f} {row['waypoint_success']:8.0%} {row['payload_success']:8.0%}"
              + ("  paper quality" if row["paper_quality"] else ""), flush=True)
        if row["paper_quality"] and reached is None:
            reached = row["train_minutes"]
            if not args.keep_going:
                break
        if state.episodes >= config.sac.episodes:
            break
        stop = state.episodes + args.every
    print(f"# load average {os.getloadavg()[0]:.2f}; {(time.perf_counter() - started) / 60:.1f} min with the evaluations")
    print(f"minutes_to_paper_quality: {reached:.1f}" if reached is not None else "minutes_to_paper_quality: not reached")
    return 0


if __name__ == "__main__":
    sys.exit(main())
