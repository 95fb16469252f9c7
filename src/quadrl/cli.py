"""The ``quadrl`` command. Each subcommand parses its arguments and calls one plain function."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadrl import __version__


def _summary_table(summary: dict) -> str:
    def fmt(mean, std=None, digits=3):
        if mean is None or mean != mean:
            return "-"
        return f"{mean:.{digits}f}" + ("" if std is None or std != std else f" ({std:.{digits}f})")

    lines = [
        f"controller          {summary['controller']}",
        f"task                {summary['task']} ({'with' if summary['disturbances'] else 'no'} disturbances, vehicles: {summary['vehicles']})",
        f"tests               {summary['tests']}",
        f"successes           {summary['successes']}",
        f"success rate        {summary['success_rate']:.1%}",
        "failures            " + ", ".join(f"{k} {v}" for k, v in summary["failures"].items()),
    ]
    if summary["task"] == "waypoint":
        lines += [
            f"settling time (s)   {fmt(summary['settling_time_mean'], summary['settling_time_std'], 2)}",
            f"horizontal err (m)  {fmt(summary['horizontal_error_mean'], summary['horizontal_error_std'])}",
            f"vertical err (m)    {fmt(summary['vertical_error_mean'], summary['vertical_error_std'])}",
        ]
    else:
        ci = summary["completion_time_ci95"]
        lines.append(f"completion (s)      {fmt(summary['completion_time_mean'])}" + ("" if ci != ci else f" +- {ci:.3f} (95% CI)"))
    return "\n".join(lines)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from quadrl import controllers
    from quadrl.eval.protocol import EvaluationConfig, evaluate
    from quadrl.io import write_csv, write_json, write_npz

    config = EvaluationConfig(
        task=args.task, disturbances=args.disturbances, successes=args.successes, max_tests=args.max_tests,
        batch_size=args.batch_size, seed=args.seed, vehicles=args.vehicles, record_trajectories=args.trajectories,
    )
    controller = controllers.load(args.controller)
    result = evaluate(controller, config, progress=not args.quiet)
    out = Path(args.out) if args.out else Path("results") / "evaluate" / f"{args.controller}-{args.task}{'-disturbed' if config.with_disturbances else ''}"
    write_csv(out / "tests.csv", result.rows)
    write_json(out / "summary.json", result.summary)
    if args.trajectories:
        write_npz(
            out / "trajectories.npz",
            **{f"{key}_{t['test']}": t[key] for t in result.trajectories for key in ("position", "euler", "error")},
        )
    print(_summary_table(result.summary))
    print(f"wrote {out}/tests.csv and {out}/summary.json")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from quadrl.tune.cmaes import TuneConfig, log_path, tune
    from quadrl.tune.plots import plot_fitness

    config = TuneConfig(
        controller=args.controller, iterations=args.iterations, seed=args.seed, vehicles=args.vehicles,
        popsize=args.popsize, checkpoint_every=args.checkpoint_every, workers=args.workers,
    )
    out = Path(args.out) if args.out else Path("results") / "tune" / f"{args.controller}.json"
    gains = tune(config, out, resume=args.resume, progress=not args.quiet)
    figure = plot_fitness({args.controller: log_path(out)}, out.with_name(out.stem + ".fitness.png"))
    print(f"best fitness {gains.provenance['best_fitness']:.6g} after {gains.provenance['iterations']} iterations "
          f"({gains.provenance['wall_time_s'] / 60:.1f} min)")
    for name, value in {**gains.gains, **gains.trajectory}.items():
        print(f"  {name:7s} {value:.4f}")
    print(f"wrote {out}, {log_path(out)} and {figure}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from quadrl.rl.runs import run_all, select_best
    from quadrl.rl.sac import preset
    from quadrl.rl.train import TrainConfig, train

    overrides = {"episodes": args.episodes} if args.episodes else {}
    config = TrainConfig(controller=args.controller, sac=preset(args.preset, **overrides), seed=args.seed,
                         velocity_gains=args.velocity_gains)
    out = Path(args.out) if args.out else Path("results") / "train" / f"{args.controller}-{args.preset}"
    if args.runs == 1 and args.backend == "local":
        state = train(config, out, resume=args.resume, progress=not args.quiet)
        last = state.metrics[-1] if state.metrics else {}
        print(f"{args.controller} ({args.preset}): {state.episodes} episodes, {state.env_steps} steps, "
              f"{state.gradient_steps} gradient steps, {state.wall_time_s / 60:.1f} min; "
              f"last test: success {last.get('test_success', float('nan')):.0%}, error {last.get('test_error', float('nan')):.3f} m")
        print(f"wrote {out}/policy.pt, metrics.csv, checkpoint.pt")
        return 0
    policies = run_all(config, args.runs, out, backend=args.backend, resume=args.resume)
    summary = select_best(args.controller, policies, out=out)
    print(f"selected run {summary['selected']} (payload success {summary['selection_success_rate'][summary['selected']]:.1%} "
          f"on the selection set, {summary['report_success_rate']:.1%} on the report set); wrote {out}/selection.json")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from quadrl.report.experiments import CONTROLLERS, ReproduceConfig
    from quadrl.report.reproduce import (
        RetrainConfig,
        reproduce,
        reproduce_with_retraining,
    )

    config = ReproduceConfig(seed=args.seed, successes=args.successes, max_tests=args.max_tests, map_tests=args.map_tests,
                             controllers=tuple(c for c in CONTROLLERS if c in (args.controllers or CONTROLLERS)))
    command = "quadrl " + " ".join(args.argv)
    if args.retrain:
        retrain_config = RetrainConfig(preset=args.preset, runs=args.runs, tune_iterations=args.tune_iterations,
                                       episodes=args.episodes, backend=args.backend, seed=args.seed)
        print(f"--retrain: tuning both PIDs ({args.tune_iterations} CMA-ES iterations each) and training "
              f"{args.runs} run(s) of each learned controller (preset {args.preset}) before the experiments. "
              "With the defaults this takes hours (fast preset: about 15 min per run per core, so about 4 h "
              "on 2 cores, plus 30 min of tuning); every step resumes where it stopped if interrupted.", flush=True)
        meta = reproduce_with_retraining(config, retrain_config, args.out, progress=not args.quiet, command=command,
                                         resume=args.resume)
    else:
        meta = reproduce(config, args.out, progress=not args.quiet, command=command, resume=args.resume)
    from quadrl.report import tables

    out = Path(args.out)
    for name in ("waypoint", "payload"):
        print(f"\n{name}\n" + tables.markdown(meta["tables"][name]))
    print(f"\nwrote {out}/report.html, {out}/report.md, {out}/tables/, {out}/figures/ and {out}/experiments/ "
          f"in {meta['wall_time_s'] / 60:.1f} min")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from quadrl import controllers
    from quadrl.render import render_flight, write_gif

    controller = controllers.load(args.controller)
    frames, row = render_flight(controller, args.task, seed=args.seed, fps=args.fps, disturbances=args.disturbances,
                                size_px=args.size)
    write_gif(args.out, frames, args.fps)
    outcome = "success" if row["success"] else f"failure ({row['failure'] or 'time up'})"
    print(f"{args.controller} on the {args.task} task, seed {args.seed}: {outcome} after {row['steps']} steps ({row['duration']:.2f} s); "
          f"wrote {args.out} ({len(frames)} frames at {args.fps:g} fps)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quadrl",
        description="Robust, parameter-agnostic low-level quadrotor control (simulator, tasks, SAC and PID baselines).",
    )
    parser.add_argument("--version", action="version", version=f"quadrl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    from quadrl import controllers

    ev = sub.add_parser("evaluate", help="score a controller on a task with the paper's protocol (SPEC 8)")
    ev.add_argument("--controller", required=True, choices=controllers.available(), help="controller name")
    ev.add_argument("--task", required=True, choices=("waypoint", "payload"))
    ev.add_argument("--disturbances", action=argparse.BooleanOptionalAction, default=None,
                    help="sensor noise and motor delay (default: off for waypoint, on for payload, as the paper)")
    ev.add_argument("--successes", type=int, default=100, help="stop after this many successes (default 100)")
    ev.add_argument("--max-tests", type=int, default=1000, help="cap on the number of tests (default 1000)")
    ev.add_argument("--batch-size", type=int, default=128, help="vehicles flown in parallel (does not change results)")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--vehicles", default=None, help="vehicle set (default: the task's experiment set)")
    ev.add_argument("--trajectories", action="store_true", help="also write every flight's trajectory (npz)")
    ev.add_argument("--out", default=None, help="output folder (default results/evaluate/CONTROLLER-TASK)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=cmd_evaluate)

    tu = sub.add_parser("tune", help="tune PID gains with CMA-ES as the paper does (SPEC 6)")
    tu.add_argument("controller", choices=("pose-pid", "velocity-pid"))
    tu.add_argument("--iterations", type=int, default=1000, help="CMA-ES iterations (default 1000, the paper's)")
    tu.add_argument("--seed", type=int, default=1, help="pycma seed (>= 1)")
    tu.add_argument("--vehicles", type=int, default=100, help="evaluation vehicles (default 100, the paper's)")
    tu.add_argument("--popsize", type=int, default=None, help="candidates per iteration (default: pycma's)")
    tu.add_argument("--checkpoint-every", type=int, default=10, help="iterations between checkpoints")
    tu.add_argument("--workers", type=int, default=0, help="processes (default: one per core)")
    tu.add_argument("--out", default=None, help="gains file to write (default results/tune/CONTROLLER.json)")
    tu.add_argument("--resume", action="store_true", help="continue from the checkpoint beside --out")
    tu.add_argument("--quiet", action="store_true", help="no progress bar")
    tu.set_defaults(func=cmd_tune)

    from quadrl.rl.sac import PRESETS

    tr = sub.add_parser("train", help="train a learned controller with SAC (SPEC 7)")
    tr.add_argument("--controller", required=True, choices=("fully-learned", "fixed", "cascade"))
    tr.add_argument("--preset", default="fast", choices=sorted(PRESETS), help="hyperparameters (default fast; paper = SPEC 7 exactly)")
    tr.add_argument("--episodes", type=int, default=None, help="override the preset's episode count")
    tr.add_argument("--runs", type=int, default=1, help="independent runs; more than one selects the best on the payload course")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--backend", default="local", choices=("local", "ray"), help="local processes or Ray tasks")
    tr.add_argument("--velocity-gains", default=None, help="cascade: the velocity PID's gains file (default: the shipped tuned-velocity)")
    tr.add_argument("--resume", action="store_true", help="continue from the checkpoint(s) in --out")
    tr.add_argument("--out", default=None, help="output folder (default results/train/CONTROLLER-PRESET)")
    tr.add_argument("--quiet", action="store_true")
    tr.set_defaults(func=cmd_train)

    from quadrl.report.experiments import CONTROLLERS

    rp = sub.add_parser(
        "reproduce", help="run every experiment of the paper; tables, figures and results/report.html",
        description="Fly every controller through every experiment of the paper (SPEC 8) and write per-test CSV, "
                    "summary JSON, the tables beside the paper's, the figures, report.md and a self-contained "
                    "report.html under --out. About 5 minutes on 2 cores with the shipped controllers.")
    rp.add_argument("--out", default="results", help="output folder (default results)")
    rp.add_argument("--seed", type=int, default=0, help="seed of the test vehicles (same seed, same numbers)")
    rp.add_argument("--successes", type=int, default=100, help="successes per controller and experiment (default 100, the paper's)")
    rp.add_argument("--max-tests", type=int, default=1000, help="cap on tests per controller and experiment (default 1000)")
    rp.add_argument("--map-tests", type=int, default=1000, help="tests per controller for each success-rate map (default 1000)")
    rp.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=None, help="a subset (default: all four)")
    rp.add_argument("--resume", action="store_true",
                    help="reuse the experiments an interrupted run finished (same protocol, policies and gains)")
    rp.add_argument("--retrain", action="store_true", help="re-tune the PIDs and re-train the learned controllers first (hours)")
    rp.add_argument("--preset", default="fast", choices=sorted(PRESETS), help="--retrain: SAC preset (default fast)")
    rp.add_argument("--runs", type=int, default=10, help="--retrain: training runs per learned controller (default 10, the paper's)")
    rp.add_argument("--episodes", type=int, default=None, help="--retrain: override the preset's episode count")
    rp.add_argument("--tune-iterations", type=int, default=1000, help="--retrain: CMA-ES iterations per PID (default 1000)")
    rp.add_argument("--backend", default="local", choices=("local", "ray"), help="--retrain: local processes or Ray tasks")
    rp.add_argument("--quiet", action="store_true", help="no progress bars")
    rp.set_defaults(func=cmd_reproduce)

    rd = sub.add_parser("render", help="animate one flight as a GIF")
    rd.add_argument("--controller", required=True, choices=controllers.available())
    rd.add_argument("--task", default="payload", choices=("waypoint", "payload"))
    rd.add_argument("--seed", type=int, default=0, help="the flight is test 0 of `quadrl evaluate --seed SEED`")
    rd.add_argument("--disturbances", action=argparse.BooleanOptionalAction, default=None,
                    help="sensor noise and motor delay (default: the task's experiment setting)")
    rd.add_argument("--fps", type=float, default=10.0, help="frames per second of flight time (default 10; at most 40)")
    rd.add_argument("--size", type=int, default=480, help="frame size in pixels (default 480)")
    rd.add_argument("--out", default="flight.gif", help="GIF to write (default flight.gif)")
    rd.set_defaults(func=cmd_render)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except ValueError as err:
        print(f"quadrl {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
