"""The ``quadrl`` command. Each subcommand parses its arguments and calls one plain function.

Building the parser imports nothing heavy (choices come from :mod:`quadrl.names`), so ``--help``
is instant; every option's value is checked (:mod:`quadrl.cli_checks`) before a command starts.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from quadrl import __version__, names
from quadrl import cli_checks as checks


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
        if "legs_mean_s" in summary:
            lines.append("legs (s)            " + ", ".join(f"{leg} {fmt(t)}" for leg, t in summary["legs_mean_s"].items())
                         + " (mean over the successes)")
    return "\n".join(lines)


def cmd_evaluate(args: argparse.Namespace) -> int:
    disturbed = args.task == "payload" if args.disturbances is None else args.disturbances
    default_out = Path("results") / "evaluate" / f"{args.controller}-{args.task}{'-disturbed' if disturbed else ''}"
    out = checks.output_dir("--out", default_out) if args.out is None else args.out

    from quadrl import controllers
    from quadrl.eval.protocol import EvaluationConfig, evaluate
    from quadrl.io import write_csv, write_json

    config = EvaluationConfig(
        task=args.task, disturbances=_disturbances(args), successes=args.successes, max_tests=args.max_tests,
        batch_size=args.batch_size, seed=args.seed, vehicles=args.vehicles, record_trajectories=args.trajectories,
        control_hz=args.control_hz,
    )
    controller = getattr(args, "loaded_controller", None) or controllers.load(args.controller)
    result = evaluate(controller, config, progress=not args.quiet)
    write_csv(out / "tests.csv", result.rows)
    write_json(out / "summary.json", result.summary)
    if args.trajectories:
        from quadrl.eval.trajectories import write_trajectories

        write_trajectories(out / "trajectories.npz", result.trajectories)
    print(_summary_table(result.summary))
    print(f"wrote {out}/tests.csv and {out}/summary.json")
    return 0


INTEGRAL_HELP = ("learned controllers: fly the network alone, as the paper does, without the position integral that "
                 "removes its steady-state offset (default: with it)")
SYMMETRY_HELP = ("learned controllers: fly the network as trained, without the mirror average its policy file asks "
                 "for (the shipped adaptive one: quadrl.policy.symmetry; default: as the file says)")
ALLOCATION_HELP = ("learned controllers: send the motor commands as the network gives them, without the motor "
                   "allocation its policy file asks for (quadrl.policy.allocation; default: as the file says)")
POLICY_HELP = ("a policy file of `quadrl train` (policy.safetensors) for a learned controller (fully-learned, fixed, "
               "cascade, adaptive); refused for the others (default: the controller's shipped policy)")
GAINS_HELP = ("a gains file of `quadrl tune` or a shipped name (paper-pose, ...) for pose-pid or velocity-pid, or for "
              "the cascade's velocity PID (instead of the gains its policy was trained with); refused for the others "
              "(default: the shipped tuned gains)")


def validate_controller_files(args: argparse.Namespace) -> None:
    """--policy and --gains: refused where the controller has no such file, and the files
    loaded now, so that a missing, empty or foreign one fails in one line before any work."""
    args.loaded_controller = None
    integral = not getattr(args, "no_integral", False)
    symmetry = not getattr(args, "no_symmetry", False)
    allocation = not getattr(args, "no_allocation", False)
    if args.policy is None and args.gains is None and integral and symmetry and allocation:
        return
    from quadrl.eval.stress import load_controller

    args.loaded_controller = load_controller(args.controller, args.policy, args.gains, integral=integral,
                                             symmetry=symmetry, allocation=allocation)


def _input_path(option: str, value):
    """A file path given on the command line: not empty (the loaders judge the file)."""
    if not str(value).strip():
        raise checks.OptionError(f"{option} = {str(value)!r} is empty; give a file")
    return str(value)


def _disturbances(args: argparse.Namespace):
    """--disturbances and every --disturbance KEY=VALUE as one ``disturbances=`` value: the
    assignments go on top of the paper's pair when disturbances are on (the task's default or
    --disturbances), on top of nothing with --no-disturbances."""
    if not args.disturbance:
        return args.disturbances
    from quadrl.envs.effects import PAPER_DISTURBANCES, parse_assignments

    on = args.task == "payload" if args.disturbances is None else args.disturbances
    return parse_assignments(args.disturbance, PAPER_DISTURBANCES if on else {})


def cmd_stress(args: argparse.Namespace) -> int:
    from quadrl.eval.stress import StressConfig, parse_levels, stress

    config = StressConfig(
        controllers=tuple(args.controllers or ()), axes=tuple(args.axes or names.STRESS_AXES),
        levels=parse_levels(args.levels), tests=args.tests, vehicles=args.vehicles, control_hz=args.control_hz,
        seed=args.seed, policy=args.policy, gains=args.gains,
    )
    if args.backend == "ray":
        _require_ray("--backend ray")
    meta = stress(config, args.out, backend=args.backend, workers=args.workers, progress=not args.quiet,
                  resume=args.resume, command="quadrl " + " ".join(args.argv))
    from quadrl.report.stress_figure import LABELS

    print(f"{'controller':18s} {'axis':14s} " + "level: success rate")
    for controller in config.names():
        for axis in config.axes:
            cells = [f"{r['level']:g}: {r['success_rate']:.0%}" for r in meta["rows"]
                     if r["controller"] == controller and r["axis"] == axis]
            print(f"{LABELS.get(controller, controller):18s} {axis:14s} " + "  ".join(cells))
    from quadrl.eval.separation import summary_lines

    for result in meta["separation"].values():
        print("\n".join(summary_lines(result)))
    for line in meta["ladder_notes"]:
        print(line)
    print(f"wrote {args.out}/stress.csv, stress.json and stress.png in {meta['wall_time_s'] / 60:.1f} min")
    return 0


def validate_stress(args: argparse.Namespace) -> None:
    """--policy and --gains: each must fit exactly one of the flown controllers, whose file is
    loaded now (one line for a missing, empty or foreign file, before any work)."""
    if args.policy is None and args.gains is None:
        return
    from quadrl.eval.stress import StressConfig, load_controller

    files = StressConfig(controllers=tuple(args.controllers or ()), policy=args.policy, gains=args.gains).file_targets()
    for controller, given in files.items():
        load_controller(controller, given.get("policy"), given.get("gains"))


def cmd_tune(args: argparse.Namespace) -> int:
    out = checks.output_file("--out", Path("results") / "tune" / f"{args.controller}.json") if args.out is None else args.out

    from quadrl.tune.cmaes import TuneConfig, log_path, tune
    from quadrl.tune.plots import plot_fitness

    config = TuneConfig(
        controller=args.controller, iterations=args.iterations, seed=args.seed, vehicles=args.vehicles,
        popsize=args.popsize, checkpoint_every=args.checkpoint_every, workers=args.workers,
    )
    gains = tune(config, out, resume=args.resume, progress=not args.quiet)
    figure = plot_fitness({args.controller: log_path(out)}, out.with_name(out.stem + ".fitness.png"))
    print(f"best fitness {gains.provenance['best_fitness']:.6g} after {gains.provenance['iterations']} iterations "
          f"({gains.provenance['wall_time_s'] / 60:.1f} min)")
    for name, value in {**gains.gains, **gains.trajectory}.items():
        print(f"  {name:7s} {value:.4f}")
    print(f"wrote {out}, {log_path(out)} and {figure}")
    return 0


TRAIN_OMP_WAIT_POLICY = "PASSIVE"
"""OpenMP's wait policy for ``quadrl train`` (``OMP_WAIT_POLICY``, set before torch loads; a
value the user set wins) [chosen: measured with a 400-300 gradient step at 2 threads on the
2-core machine while 6 other processes ran: 1621 ms with the default spinning waits, 104 ms
passive; 1 thread: 129 ms. A spinning thread holds a core its partner needs whenever the
cores are shared, a test suite or a second run beside it]."""


def validate_train(args: argparse.Namespace) -> None:
    os.environ.setdefault("OMP_WAIT_POLICY", TRAIN_OMP_WAIT_POLICY)  # before anything below imports torch
    if args.velocity_gains is not None and args.controller != "cascade":
        raise ValueError(f"velocity_gains (--velocity-gains) is for the cascade only, not controller = {args.controller!r}")
    if args.preset is None:
        args.preset = "adaptive" if args.controller == "adaptive" else "fast"
    if args.episodes is not None and args.env_steps is not None:
        raise ValueError("--episodes and --env-steps are two budgets: give one of them")
    if args.history is not None and args.controller != "adaptive":
        raise ValueError(f"--history is for the adaptive controller only, not --controller {args.controller}")
    if args.adaptive_config is not None:
        if args.controller != "adaptive":
            raise ValueError(f"--adaptive-config is for the adaptive controller only, not --controller {args.controller}")
        args.adaptive = adaptive_config_file(args.adaptive_config, args.history)  # a bad file fails before training starts
    if args.backend == "ray":
        _require_ray("--backend ray")
    if args.init_policy is not None and not args.resume:  # a resumed run has its actor in its checkpoint
        from quadrl.policy.file import load_policy

        try:
            load_policy(args.init_policy, args.controller)  # a missing or foreign file fails before any training
        except ValueError as err:
            raise ValueError(f"--init-policy: {err}") from None
    if args.velocity_gains is not None:
        from quadrl.controllers.pose_pid import VelocityPID

        VelocityPID(args.velocity_gains)  # a missing or bad gains file fails here, not after the first episodes
    if args.device == "cuda":
        from quadrl.rl.sac import resolve_device

        try:
            resolve_device("cuda")
        except ValueError as err:
            raise ValueError(f"--device cuda: {str(err).split(': ', 1)[1]}") from None


def adaptive_config_file(path: str, history: int | None):
    """The :class:`~quadrl.rl.adaptive.AdaptiveConfig` of a JSON file of its fields (any subset;
    ``ranges`` by name, each ``{"lo", "hi", "p", "log"}``), ``history`` (``--history``) over
    the file's. One-line ``ValueError`` naming the file."""
    import json

    from quadrl.rl.adaptive import AdaptiveConfig

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"--adaptive-config: {path} does not exist") from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ValueError(f"--adaptive-config: {path} is not a readable JSON file ({str(err).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f"--adaptive-config: {path} must hold a JSON object of AdaptiveConfig fields")
    if history is not None:
        data["history"] = history
    try:
        return AdaptiveConfig.from_dict(data)
    except (TypeError, ValueError) as err:
        raise ValueError(f"--adaptive-config {path}: {err}") from None


def cmd_train(args: argparse.Namespace) -> int:
    out = checks.output_dir("--out", Path("results") / "train" / f"{args.controller}-{args.preset}") if args.out is None else args.out

    from quadrl.pipeline.selection import select_best
    from quadrl.rl.runs import run_all
    from quadrl.rl.sac import preset
    from quadrl.rl.train import TrainConfig, train

    overrides = {}
    if args.episodes is not None:
        overrides = {"episodes": args.episodes, "env_steps": 0}  # episodes become the budget, whatever the preset counted
    if args.env_steps is not None:
        overrides = {"env_steps": args.env_steps}
    adaptive = getattr(args, "adaptive", None)
    if args.controller == "adaptive" and adaptive is None:
        from quadrl.rl.adaptive import AdaptiveConfig

        adaptive = AdaptiveConfig(history=8 if args.history is None else args.history)
    if args.init_policy is not None:
        overrides["initial_random_steps"] = 0  # a warm start collects with its actor from the first step
    if args.initial_alpha is not None:
        overrides["initial_alpha"] = args.initial_alpha
    if args.prior_weight:
        overrides["prior_weight"] = args.prior_weight
    if args.target_entropy is not None:
        overrides["target_entropy"] = args.target_entropy
    config = TrainConfig(controller=args.controller, sac=preset(args.preset, **overrides), seed=args.seed,
                         velocity_gains=args.velocity_gains, adaptive=adaptive, init_policy=args.init_policy,
                         critic_warmup=args.critic_warmup)
    if args.runs == 1 and args.backend == "local":
        state = train(config, out, resume=args.resume, progress=not args.quiet, device=args.device)
        last = state.metrics[-1] if state.metrics else {}
        print(f"{args.controller} ({args.preset}): {state.episodes} episodes, {state.env_steps} steps, "
              f"{state.gradient_steps} gradient steps, {state.wall_time_s / 60:.1f} min; "
              f"last test: success {last.get('test_success', float('nan')):.0%}, error {last.get('test_error', float('nan')):.3f} m")
        from quadrl.rl.train import CHECKPOINT, POLICY

        print(f"wrote {out}/{POLICY}, metrics.csv, {CHECKPOINT}")
        return 0
    policies = run_all(config, args.runs, out, backend=args.backend, resume=args.resume, device=args.device)
    summary = select_best(args.controller, policies, out=out)
    print(f"selected run {summary['selected']} (payload success {summary['selection_success_rate'][summary['selected']]:.1%} "
          f"on the selection set, {summary['report_success_rate']:.1%} on the report set); wrote {out}/selection.json")
    return 0


RETRAIN_DEFAULTS = {"preset": "fast", "runs": 10, "episodes": None, "tune_iterations": 1000, "backend": "local"}
"""``quadrl reproduce --retrain`` options and their defaults [paper 5: 10 runs; paper 4.1.1: 1000
CMA-ES iterations]; given without ``--retrain`` they are refused, not ignored."""


def validate_reproduce(args: argparse.Namespace) -> None:
    given = [f"--{k.replace('_', '-')}" for k in RETRAIN_DEFAULTS if getattr(args, k) is not None]
    if given and not args.retrain:
        raise ValueError(f"{', '.join(given)}: only with --retrain (they set the re-tuning and re-training); add --retrain or drop them")
    for key, default in RETRAIN_DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, default)
    if args.max_tests < args.successes:
        raise ValueError(f"--max-tests = {args.max_tests} must be >= --successes = {args.successes}")
    if args.retrain and args.backend == "ray":
        _require_ray("--backend ray")


def cmd_reproduce(args: argparse.Namespace) -> int:
    from quadrl.report.experiments import CONTROLLERS, ReproduceConfig
    from quadrl.report.reproduce import (
        RetrainConfig,
        reproduce,
        reproduce_with_retraining,
    )

    config = ReproduceConfig(seed=args.seed, successes=args.successes, max_tests=args.max_tests, map_tests=args.map_tests,
                             controllers=tuple(c for c in CONTROLLERS if c in (args.controllers or CONTROLLERS)),
                             stress_tests=args.stress_tests)
    command = "quadrl " + " ".join(args.argv)
    if args.retrain:
        retrain_config = RetrainConfig(preset=args.preset, runs=args.runs, tune_iterations=args.tune_iterations,
                                       episodes=args.episodes, backend=args.backend, seed=args.seed)
        print(f"--retrain: tuning both PIDs ({args.tune_iterations} CMA-ES iterations each) and training "
              f"{args.runs} run(s) of each of the paper's learned controllers (preset {args.preset}) before the experiments "
              "(the adaptive controller flies its shipped policy: train one with `quadrl train --controller adaptive`). "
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
    from quadrl.envs.render import write_gif
    from quadrl.eval.render import render_flight

    controller = getattr(args, "loaded_controller", None) or controllers.load(args.controller)
    frames, row = render_flight(controller, args.task, seed=args.seed, fps=args.fps, disturbances=args.disturbances,
                                size_px=args.size)
    write_gif(args.out, frames, args.fps)
    outcome = "success" if row["success"] else f"failure ({row['failure'] or 'time up'})"
    print(f"{args.controller} on the {args.task} task, seed {args.seed}: {outcome} after {row['steps']} steps ({row['duration']:.2f} s); "
          f"wrote {args.out} ({len(frames)} frames at {args.fps:g} fps)")
    return 0


def _require_ray(option: str) -> None:
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise ValueError(f"{option} needs Ray, which is not installed; pip install 'quadrl[ray]' or use --backend local")


def _arg(parser: argparse.ArgumentParser, *flags: str, check: checks.Check | None = None, **kwargs) -> argparse.Action:
    """``parser.add_argument``; ``check`` (see :mod:`quadrl.cli_checks`) runs on the value in
    :func:`main`, before the command starts."""
    action = parser.add_argument(*flags, **kwargs)
    if check is not None:
        parser.set_defaults(checks=(*(parser.get_default("checks") or ()), (action.dest, flags[0], check)))
    return action


def cmd_export(args: argparse.Namespace) -> int:
    from quadrl.deploy import export

    written = export(args.controller, args.format, args.out, policy=args.policy, integral=not args.no_integral,
                     control_hz=args.control_hz, symmetry=not args.no_symmetry, allocation=not args.no_allocation)
    print(f"exported {args.controller} ({args.policy or 'shipped policy'}) as {args.format}: wrote "
          + " and ".join(str(p) for p in written))
    return 0

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quadrl",
        description="Robust, parameter-agnostic low-level quadrotor control (simulator, tasks, SAC and PID baselines).",
    )
    parser.add_argument("--version", action="version", version=f"quadrl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    count, seed = checks.COUNT, checks.SEED

    ev = sub.add_parser("evaluate", help="score a controller on a task with the paper's protocol (SPEC 8)",
                        description="Fly tests of a controller on a task until --successes successes or --max-tests "
                                    "tests, and write per-test rows (tests.csv) and a summary (summary.json) under --out.")
    _arg(ev, "--controller", required=True, choices=names.CONTROLLERS, help="controller to score (required)")
    _arg(ev, "--task", required=True, choices=names.TASKS,
         help="waypoint: fly 1 m to a target and hold, 12.5 s; payload: the five-waypoint course with a payload (required)")
    _arg(ev, "--disturbances", action=argparse.BooleanOptionalAction, default=None,
         help="sensor noise and motor delay (default: off for waypoint, on for payload, as the paper)")
    _arg(ev, "--successes", type=int, default=100, check=count, help="stop after this many successes, >= 1 (default %(default)s, the paper's)")
    _arg(ev, "--max-tests", type=int, default=1000, check=count, help="... or after this many tests, >= 1 (default %(default)s)")
    _arg(ev, "--batch-size", type=int, default=128, check=checks.integer(1, 4096),
         help="vehicles flown in parallel, 1 to 4096 (default %(default)s; does not change the results)")
    _arg(ev, "--seed", type=int, default=0, check=seed,
         help=f"seed of the test vehicles and starts, 0 to {checks.SEED_MAX} (default %(default)s; same seed, same numbers)")
    _arg(ev, "--vehicles", default=None, choices=names.VEHICLE_SETS,
         help="vehicle set (default: the task's experiment set; agile-waypoint and agile-payload are SPEC 10's agile ones)")
    _arg(ev, "--control-hz", type=float, default=None, check=checks.control_hz,
         help="control rate in Hz, 1 to 1000 (default: 100 on agile sets, else 40, as SPEC 10 and the paper)")
    _arg(ev, "--disturbance", action="append", default=[], metavar="KEY=VALUE",
         help="add a SPEC 10 effect, repeatable: noise=0.1, motor_delay=0.7, latency=2, wind=0.1 (steady, drawn "
              "direction), wind.gust=0.05, wind.mean=[0.1,0,0], motor_fault=0.7, motor_fault.motor=2, rpm_max=8000, "
              "inertia_scale=0.5, payload=0.6; on top of the paper's pair when disturbances are on")
    _arg(ev, "--policy", default=None, metavar="PATH", check=_input_path, help=POLICY_HELP)
    _arg(ev, "--gains", default=None, metavar="PATH", check=_input_path, help=GAINS_HELP)
    _arg(ev, "--no-integral", action="store_true", help=INTEGRAL_HELP)
    _arg(ev, "--no-symmetry", action="store_true", help=SYMMETRY_HELP)
    _arg(ev, "--no-allocation", action="store_true", help=ALLOCATION_HELP)
    _arg(ev, "--trajectories", action="store_true", help="also write every flight's trajectory (trajectories.npz, the format of quadrl.eval.trajectories)")
    _arg(ev, "--out", default=None, check=checks.output_dir,
         help="output folder, created if missing (default results/evaluate/CONTROLLER-TASK[-disturbed])")
    _arg(ev, "--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=cmd_evaluate, validate=validate_controller_files)

    tu = sub.add_parser("tune", help="tune PID gains with CMA-ES as the paper does (SPEC 6)",
                        description="Tune a PID's 12 gains (and the pose PID's trajectory) with CMA-ES on the paper's "
                                    "fitness; writes the gains file --out, its fitness log and a fitness plot beside it.")
    _arg(tu, "controller", choices=names.PID_CONTROLLERS, help="the PID to tune")
    _arg(tu, "--iterations", type=int, default=1000, check=count, help="CMA-ES iterations, >= 1 (default %(default)s, the paper's)")
    _arg(tu, "--seed", type=int, default=1, check=checks.integer(1, checks.SEED_MAX),
         help=f"pycma seed, 1 to {checks.SEED_MAX} (default %(default)s; pycma reads 0 as 'from the clock')")
    _arg(tu, "--vehicles", type=int, default=100, check=checks.integer(1, 1000),
         help="evaluation vehicles, 1 to 1000 (default %(default)s, the paper's)")
    _arg(tu, "--popsize", type=int, default=None, check=checks.integer(2, 200),
         help="candidates per iteration, 2 to 200 (default: pycma's, 4 + 3 ln(dimension) = 11)")
    _arg(tu, "--checkpoint-every", type=int, default=10, check=count, help="iterations between checkpoints, >= 1 (default %(default)s)")
    _arg(tu, "--workers", type=int, default=0, check=checks.workers, help="processes, 0 to the number of cores (default 0: one per core)")
    _arg(tu, "--out", default=None, check=checks.output_file,
         help="gains file to write, its folder created if missing (default results/tune/CONTROLLER.json)")
    _arg(tu, "--resume", action="store_true", help="continue from the checkpoint beside --out")
    _arg(tu, "--quiet", action="store_true", help="no progress bar")
    tu.set_defaults(func=cmd_tune)

    tr = sub.add_parser("train", help="train a learned controller with SAC (SPEC 7)",
                        description="Train a learned controller with SAC; writes policy.safetensors, metrics.csv and a checkpoint "
                                    "under --out (run-K/ folders and selection.json with --runs > 1).")
    _arg(tr, "--controller", required=True, choices=names.LEARNED_CONTROLLERS, help="controller to train (required)")
    _arg(tr, "--preset", default=None, choices=names.SAC_PRESETS,
         help="hyperparameters (default: fast, and adaptive for the adaptive controller; paper = SPEC 7 exactly)")
    _arg(tr, "--episodes", type=int, default=None, check=count, help="episodes to train for, >= 1 (default: the preset's budget)")
    _arg(tr, "--env-steps", type=int, default=None, check=count,
         help="transitions to train for instead, all vehicles together, >= 1 (default: the preset's budget; the adaptive preset's is 3000000)")
    _arg(tr, "--runs", type=int, default=1, check=count,
         help="independent runs, >= 1 (default %(default)s); more than one selects the best on the payload course")
    _arg(tr, "--seed", type=int, default=0, check=seed,
         help=f"seed of run 0 (run K uses SEED + K), 0 to {checks.SEED_MAX} (default %(default)s)")
    _arg(tr, "--backend", default="local", choices=names.BACKENDS, help="local processes or Ray tasks (default %(default)s)")
    _arg(tr, "--device", default=None, choices=("cpu", "cuda"),
         help="where the networks learn (default: cuda when torch sees a GPU, else cpu); the simulator runs on the CPU")
    _arg(tr, "--history", type=int, default=None, check=checks.integer(0, 64),
         help="adaptive only: past control steps the policy sees, 0 to 64 (default 8; 0 is the ablation without a history)")
    _arg(tr, "--adaptive-config", default=None,
         help="adaptive only: a JSON file of the training distribution's fields (quadrl.rl.adaptive.AdaptiveConfig: rates, "
              "shares, loads, curriculum, bonus, ranges; any subset, the rest default; --history wins over its history)")
    _arg(tr, "--velocity-gains", default=None,
         help="cascade only: the velocity PID's gains, a file or a shipped name (default: the shipped tuned-velocity)")
    _arg(tr, "--init-policy", default=None,
         help="warm start: a policy file of this controller (same preset sizes and --history) whose actor the run starts "
              "from, to fine-tune it; the critics start fresh and there are no uniform-random steps (default: none, a random actor)")
    _arg(tr, "--critic-warmup", type=int, default=0, check=checks.integer(0, 10_000_000),
         help="gradient steps at the start in which only the critics learn, 0 to 10000000 (default %(default)s; "
              "with --init-policy, so that the fresh critics learn the actor's values before they move it)")
    _arg(tr, "--initial-alpha", type=float, default=None, check=checks.number(1e-6, 100.0),
         help="the entropy temperature the run starts at, 1e-06 to 100 (default 1, SPEC 7; a warm start: about where "
              "the policy's run ended, its metrics.csv's last alpha)")
    _arg(tr, "--target-entropy", type=float, default=None, check=checks.number(-64.0, 4.0),
         help="the policy's entropy (nats, its 4 actions together) the temperature is tuned to hold, -64 to 4 (default: "
              "the preset's, -4; lower is a quieter exploring policy)")
    _arg(tr, "--prior-weight", type=float, default=0.0, check=checks.number(0.0, 100.0),
         help="with --init-policy: weight of the actor's pull back to the actions of the policy it began from, 0 to 100, "
              "times the critics' mean |Q| (default %(default)s: none; without it the shipped adaptive actor crashed "
              "within 230 gradient steps of the warm-up)")
    _arg(tr, "--resume", action="store_true", help="continue from the checkpoint(s) in --out")
    _arg(tr, "--out", default=None, check=checks.output_dir,
         help="output folder, created if missing (default results/train/CONTROLLER-PRESET)")
    _arg(tr, "--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train, validate=validate_train)

    rp = sub.add_parser(
        "reproduce", help="run every experiment of the paper; tables, figures and results/report.html",
        description="Fly every controller through every experiment of the paper (SPEC 8) and write per-test CSV, "
                    "summary JSON, the tables beside the paper's, the figures, report.md and a self-contained "
                    "report.html under --out. About 5 minutes on 2 cores with the shipped controllers.")
    _arg(rp, "--out", default="results", check=checks.output_dir, help="output folder, created if missing (default %(default)s)")
    _arg(rp, "--seed", type=int, default=0, check=seed,
         help=f"seed of the test vehicles, 0 to {checks.SEED_MAX} (default %(default)s; same seed, same numbers)")
    _arg(rp, "--successes", type=int, default=100, check=count,
         help="successes per controller and experiment, >= 1 (default %(default)s, the paper's)")
    _arg(rp, "--max-tests", type=int, default=1000, check=count,
         help="cap on tests per controller and experiment, >= --successes (default %(default)s)")
    _arg(rp, "--stress-tests", type=int, default=50, check=checks.integer(0),
         help="robustness section (SPEC 10): tests per controller, axis and level, 0 leaves it out (default %(default)s)")
    _arg(rp, "--map-tests", type=int, default=1000, check=count,
         help="tests per controller for each success-rate map, >= 1 (default %(default)s)")
    _arg(rp, "--controllers", nargs="+", choices=names.REPORT_CONTROLLERS, default=None, help="a subset (default: all five)")
    _arg(rp, "--resume", action="store_true",
         help="reuse the experiments an interrupted run finished (same protocol, policies and gains)")
    _arg(rp, "--retrain", action="store_true", help="re-tune the PIDs and re-train the learned controllers first (hours)")
    retrain = RETRAIN_DEFAULTS
    _arg(rp, "--preset", default=None, choices=names.SAC_PRESETS, help=f"--retrain: SAC preset (default {retrain['preset']})")
    _arg(rp, "--runs", type=int, default=None, check=count,
         help=f"--retrain: training runs per learned controller, >= 1 (default {retrain['runs']}, the paper's)")
    _arg(rp, "--episodes", type=int, default=None, check=count, help="--retrain: episodes per run, >= 1 (default: the preset's)")
    _arg(rp, "--tune-iterations", type=int, default=None, check=count,
         help=f"--retrain: CMA-ES iterations per PID, >= 1 (default {retrain['tune_iterations']}, the paper's)")
    _arg(rp, "--backend", default=None, choices=names.BACKENDS,
         help=f"--retrain: local processes or Ray tasks (default {retrain['backend']})")
    _arg(rp, "--quiet", action="store_true", help="no progress bars")
    rp.set_defaults(func=cmd_reproduce, validate=validate_reproduce)

    rd = sub.add_parser("render", help="animate one flight as a GIF",
                        description="Fly test 0 of `quadrl evaluate --task TASK --seed SEED` and draw it as a looping GIF.")
    _arg(rd, "--controller", required=True, choices=names.CONTROLLERS, help="controller to fly (required)")
    _arg(rd, "--task", default="payload", choices=names.TASKS, help="task to fly (default %(default)s)")
    _arg(rd, "--seed", type=int, default=0, check=seed,
         help=f"the flight is test 0 of `quadrl evaluate --seed SEED`, 0 to {checks.SEED_MAX} (default %(default)s)")
    _arg(rd, "--disturbances", action=argparse.BooleanOptionalAction, default=None,
         help="sensor noise and motor delay (default: the task's experiment setting)")
    _arg(rd, "--fps", type=float, default=10.0, check=checks.fps,
         help=f"frames per second of flight time, {checks.FPS_MIN:g} to {names.CONTROL_HZ} (default %(default)g)")
    _arg(rd, "--size", type=int, default=480, check=checks.integer(64, 2048), help="frame size in pixels, 64 to 2048 (default %(default)s)")
    _arg(rd, "--policy", default=None, metavar="PATH", check=_input_path, help=POLICY_HELP)
    _arg(rd, "--gains", default=None, metavar="PATH", check=_input_path, help=GAINS_HELP)
    _arg(rd, "--no-integral", action="store_true", help=INTEGRAL_HELP)
    _arg(rd, "--no-symmetry", action="store_true", help=SYMMETRY_HELP)
    _arg(rd, "--no-allocation", action="store_true", help=ALLOCATION_HELP)
    _arg(rd, "--out", default="flight.gif", check=checks.output_file, help="GIF to write, its folder created if missing (default %(default)s)")
    rd.set_defaults(func=cmd_render, validate=validate_controller_files)

    sr = sub.add_parser("stress", help="robustness suite: success against severity of each disturbance (SPEC 10)",
                        description="Fly the payload course with the paper's disturbances plus one effect at a time, "
                                    "at every level of its ladder, for every controller; the same tests for all "
                                    "(paired). Writes stress.csv (success rates with Wilson 95% intervals), "
                                    "stress.json (command, commit, ladders, thresholds, wall time, and for each controller beside the paper's "
                                    "three the levels where it parts from them: python -m quadrl.eval.separation) and stress.png.")
    _arg(sr, "--controllers", nargs="+", choices=names.CONTROLLERS, default=None,
         help="controllers to compare (default: fully-learned cascade fixed pose-pid adaptive, and raptor when installed)")
    _arg(sr, "--axes", nargs="+", choices=names.STRESS_AXES, default=None, help="axes to stress (default: all nine)")
    _arg(sr, "--levels", action="append", default=[], metavar="AXIS=v1,v2,...",
         help="replace an axis' ladder, repeatable, e.g. latency=0,2,4 (default: the built-in ladders; first = the paper's)")
    _arg(sr, "--tests", type=int, default=200, check=count, help="tests per controller, axis and level, >= 1 (default %(default)s)")
    _arg(sr, "--vehicles", default="payload-experiment", choices=names.VEHICLE_SETS,
         help="vehicle set (default %(default)s; agile-payload flies at 100 Hz)")
    _arg(sr, "--control-hz", type=float, default=None, check=checks.control_hz,
         help="control rate in Hz, 1 to 1000 (default: the vehicle set's, 40 for the paper's)")
    _arg(sr, "--seed", type=int, default=0, check=seed, help="seed of the tests (default %(default)s)")
    _arg(sr, "--policy", default=None, metavar="PATH", check=_input_path,
         help="a policy file of `quadrl train` for the one learned controller among --controllers (refused when "
              "they hold none or several; default: the shipped policies)")
    _arg(sr, "--gains", default=None, metavar="PATH", check=_input_path,
         help="a gains file or shipped name for the one controller among --controllers with PID gains: pose-pid, "
              "velocity-pid, or the cascade's velocity PID (refused when they hold none or several; default: the shipped gains)")
    _arg(sr, "--out", default="results/stress", check=checks.output_dir, help="output folder (default %(default)s)")
    _arg(sr, "--backend", default="local", choices=names.BACKENDS, help="local processes or Ray tasks (default %(default)s)")
    _arg(sr, "--workers", type=int, default=None, check=checks.integer(1, 64),
         help="local worker processes (default: one per core)")
    _arg(sr, "--resume", action="store_true", help="reuse the jobs a previous run with the same protocol finished")
    _arg(sr, "--quiet", action="store_true", help="no progress bar")
    sr.set_defaults(func=cmd_stress, validate=validate_stress)

    from quadrl import deploy

    ex = sub.add_parser("export", help="write a learned controller's policy as ONNX, dependency-free C or safetensors",
                        description="Export a learned controller for deployment, as quadrl flies it (with its position "
                                    "integral unless --no-integral): ONNX (obs float32 [N, 12] and the integral state float64 "
                                    "[N, 3] -> action float32 [N, 4] and the next state; the adaptive controller's window is a further "
                                    "state, window [N, 16K+1], and its motor allocation another, allocation [N, 8]; provenance in its "
                                    "metadata) or a C99 .h/.c pair (no allocation of memory, only math.h; the integral, window and motor "
                                    "allocation in its state struct; the cascade with "
                                    "its velocity PID) or a safetensors policy file (quadrl's own format, the network alone; "
                                    "converts a legacy .pt). Same input, same bytes.")
    ex.add_argument("--controller", required=True, choices=deploy.EXPORTABLE,
                    help=f"learned controller to export, one of {', '.join(deploy.EXPORTABLE)} (required)")
    ex.add_argument("--policy", default=None, help="policy file (default: the controller's shipped policy)")
    ex.add_argument("--format", required=True, choices=deploy.FORMATS,
                    help="onnx (obs [N, 12], state [N, 3] -> action [N, 4], state_out), c (a C99 .h/.c pair) or safetensors (required)")
    ex.add_argument("--no-integral", action="store_true",
                    help="onnx and c: the network alone, as the paper flies it (obs [N, 12] -> action [N, 4]), without the "
                         "position integral (default: with it)")
    ex.add_argument("--no-symmetry", action="store_true",
                    help="onnx and c: the network as trained, without the mirror average its policy file asks for "
                         "(quadrl.policy.symmetry; default: as the file says)")
    ex.add_argument("--no-allocation", action="store_true",
                    help="onnx and c: the network's motor commands as they are, without the motor allocation its "
                         "policy file asks for (quadrl.policy.allocation; default: as the file says)")
    ex.add_argument("--out", required=True, help="onnx: the .onnx file; c: NAME.c (NAME.h is written beside it); "
                                                 "safetensors: NAME.safetensors")
    _arg(ex, "--control-hz", type=float, default=None, check=checks.control_hz,
         help="onnx and c: the control rate the export's state is stepped at (position integral, the cascade's "
              "velocity PID, the adaptive window's period entry), 1 to 1000 Hz (default: 40, as the paper; the "
              "adaptive controller was trained at 40 and 100)")
    ex.set_defaults(func=cmd_export)
    return parser


def check_arguments(args: argparse.Namespace) -> None:
    """Before the command starts: every option's check, then the command's checks across options
    (``validate``), then the outputs (which creates the output folders). ``ValueError`` on the
    first bad value."""
    outputs = (checks.output_dir, checks.output_file)
    declared = getattr(args, "checks", ())

    def run(selected) -> None:
        for dest, option, check in selected:
            if getattr(args, dest) is not None:
                setattr(args, dest, check(option, getattr(args, dest)))

    run([c for c in declared if c[2] not in outputs])
    if getattr(args, "validate", None) is not None:
        args.validate(args)
    run([c for c in declared if c[2] in outputs])


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        check_arguments(args)
        return args.func(args)
    except ValueError as err:
        print(f"quadrl {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a file system refusal (disk full, permissions) once the work started
        where = f" {err.filename!r}" if err.filename else ""
        print(f"quadrl {args.command}: error: cannot use{where}: {err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        hint = "; run it again with --resume to continue" if hasattr(args, "resume") else ""
        print(f"\nquadrl {args.command}: interrupted{hint}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
