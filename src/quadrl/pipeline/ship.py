"""Ship a trained run as a named controller: copy its ``policy.safetensors`` into
``quadrl/data/policies/NAME.safetensors`` (checked with :func:`quadrl.policy.file.load_policy`
first) and write ``NAME.json`` beside it with the run's provenance
(preset and its values, seed, episodes, steps, wall time, commit, command) and, when given, the
selection that chose it; ``NAME.metrics.csv`` holds the shipped run's training curve and
``NAME.runs.csv`` those of every run it was selected from.

    .venv/bin/python -m quadrl.pipeline.ship RUN_DIR NAME --command "quadrl train ..." [--selection SELECTION_JSON]
        [--integral-radius R] [--integral-limit L] [--integral-gain K] [--integral-speed S]
        [--symmetry half-turn|half-turn+diagonals] [--motor-allocation] [--allocation-* ...]
    .venv/bin/python -m quadrl.pipeline.ship NAME --reselect --selection SELECTION_JSON --command "..."
    .venv/bin/python -m quadrl.pipeline.ship NAME --reflown [--integral-* ...] [--symmetry half-turn|half-turn+diagonals]
        [--motor-allocation] [--allocation-gain K] [--allocation-average T] [--allocation-gate G] [--allocation-floor F]
        [--allocation-band B] [--allocation-yaw-free] --command "..."

``--integral-*`` ship the policy with its own position-integral constants
(:class:`quadrl.policy.integral.IntegralSettings`, recorded in the policy file's metadata, so
every loader and export flies them); ``--symmetry half-turn`` (or ``half-turn+diagonals``) ships it averaged with its mirror
image (:mod:`quadrl.policy.symmetry`, recorded the same way); ``--motor-allocation`` ships it with
the motor allocation (:mod:`quadrl.policy.allocation`: the module's K, T, G, F, or those the
``--allocation-*`` options give, which imply it). The tensors stay the run's.
``--reflown`` changes only those flight settings of a policy already shipped (the given
``--integral-*`` and ``--allocation-*`` replace its own, the rest kept), without its run folder.

The curves come from the selection's ``runs`` folders where it lists them
(``python -m quadrl.pipeline.selection``), else from its policies' folders.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from dataclasses import asdict
from pathlib import Path

from quadrl.controllers.learned import LEARNED, load_actor, shipped_policy_path
from quadrl.io import git_commit, write_csv, write_json
from quadrl.policy.file import load_policy
from quadrl.policy.allocation import AllocationSettings
from quadrl.policy.integral import IntegralSettings
from quadrl.policy.symmetry import SYMMETRIES, symmetry_from_metadata
from quadrl.rl.train import CHECKPOINT, POLICY, load_checkpoint


def ship(run_dir: str | Path, name: str, command: str, selection: dict | None = None,
         integral: IntegralSettings | None = None, symmetry: str | None = None,
         allocation: AllocationSettings | None = None) -> Path:
    """Ship ``run_dir``'s policy as ``name``; ``integral``: the position-integral constants it
    flies with, ``symmetry``: the symmetry it is averaged over (:mod:`quadrl.policy.symmetry`),
    ``allocation``: its motor allocation (:mod:`quadrl.policy.allocation`; each written into the
    shipped policy file's metadata; None: the file as trained)."""
    run_dir = Path(run_dir)
    policy = run_dir / POLICY
    if not policy.exists():
        raise ValueError(f"{policy} does not exist: the run has not finished")
    _, saved = load_policy(policy, name)
    state, config = load_checkpoint(run_dir / CHECKPOINT)
    target = shipped_policy_path(name)
    target.parent.mkdir(parents=True, exist_ok=True)
    flown = {}  # what the shipped file adds to the run's metadata
    if integral is not None:
        flown["position_integral"] = integral.to_dict()
    if symmetry is not None:
        symmetry_from_metadata({"symmetry": symmetry}, name, where="--symmetry")
        flown["symmetry"] = symmetry
    if allocation is not None:
        flown["motor_allocation"] = allocation.to_dict()
    if flown:
        save_with(policy, name, flown, target)
    else:
        shutil.copyfile(policy, target)
    with open(run_dir / "metrics.csv", newline="") as f:
        curve = list(csv.DictReader(f))
    meta = {
        "controller": saved["controller"], "preset": saved["preset"], "sac": asdict(config.sac), "seed": saved["seed"],
        "episodes": state.episodes, "env_steps": state.env_steps, "gradient_steps": state.gradient_steps,
        "wall_time_s": state.wall_time_s, "commit": git_commit(), "command": command,
        "runs": len(_run_dirs(run_dir, selection)), "selection": selection,
        "last_test_point": curve[-1] if curve else None,
    }
    if config.adaptive is not None:  # its window and its training distribution, as trained
        meta["adaptive"] = config.adaptive.to_dict()
    meta.update(flown)
    write_json(target.with_suffix(".json"), meta)
    shutil.copyfile(run_dir / "metrics.csv", target.with_suffix(".metrics.csv"))
    write_csv(target.with_suffix(".runs.csv"), runs_metrics(_run_dirs(run_dir, selection)))
    return target


def save_with(policy: Path, name: str, flown: dict, target: Path) -> None:
    """``policy``'s actor and metadata, with ``flown`` (``position_integral``, ``symmetry``,
    ``motor_allocation``) added,
    as ``target`` (save_policy refuses to write a file load_policy would not read)."""
    from quadrl.policy.file import save_policy

    actor, metadata = load_actor(policy, name)
    kept = {k: v for k, v in metadata.items() if k not in ("format", "version")}
    save_policy(target, actor, {**kept, **flown})


def reflown(name: str, command: str, integral: dict | None = None, symmetry: str | None = None,
            allocation: dict | None = None) -> Path:
    """Fly a shipped policy otherwise: its file gets ``integral`` (fields of
    :class:`~quadrl.policy.integral.IntegralSettings` that replace those it flies with now, the
    rest kept), ``symmetry`` and ``allocation`` (fields of
    :class:`~quadrl.policy.allocation.AllocationSettings` over those it flies with, else the
    module's; ``{}``: the module's) in its metadata, and its provenance the same fields and
    ``command``. The tensors, the training provenance and the curves stay; no run folder is
    needed (the one it was trained in may be long gone)."""
    target = shipped_policy_path(name)
    if not target.exists():
        raise ValueError(f"no {name!r} policy is shipped to fly otherwise: ship a run with `python -m quadrl.pipeline.ship RUN_DIR {name} ...`")
    if not integral and symmetry is None and allocation is None:
        raise ValueError("--reflown needs --integral-*, --symmetry or --motor-allocation: what to fly otherwise")
    _, metadata = load_policy(target, name)
    flown = {}
    if integral:
        now = IntegralSettings.from_metadata(metadata, where=f"policy file {target}").to_dict()
        flown["position_integral"] = IntegralSettings(**{**now, **integral}).to_dict()
    if symmetry is not None:
        symmetry_from_metadata({"symmetry": symmetry}, name, where="--symmetry")
        flown["symmetry"] = symmetry
    if allocation is not None:
        now = AllocationSettings.from_metadata(metadata, where=f"policy file {target}") or AllocationSettings()
        flown["motor_allocation"] = AllocationSettings(**{**now.to_dict(), **allocation}).to_dict()
    provenance = target.with_suffix(".json")
    meta = json.loads(provenance.read_text())
    save_with(target, name, flown, target)
    meta.update({**flown, "command": command})
    write_json(provenance, meta)
    return target


def reselect(name: str, selection: dict, command: str) -> Path:
    """Record a new selection for a shipped policy that it chose again (runs added later, under
    other seeds): the policy file and its training provenance stay as they are; the selection,
    the run count, the ``selection_command`` and ``NAME.runs.csv`` become the new ones. A
    selection that chose another policy is refused: ship that run with :func:`ship`."""
    target = shipped_policy_path(name)
    chosen = Path(selection["selected_policy"])
    if not target.exists():
        raise ValueError(f"no {name!r} policy is shipped to keep: ship a run with `python -m quadrl.pipeline.ship RUN_DIR {name} ...`")
    if not chosen.exists() or chosen.read_bytes() != target.read_bytes():
        raise ValueError(f"the selection chose {chosen}, not the shipped {name!r} policy: ship that run with "
                         f"`python -m quadrl.pipeline.ship RUN_DIR {name} --selection ...`")
    if selection.get("controller") != name:
        raise ValueError(f"the selection is of {selection.get('controller')!r} runs, not {name!r} ones")
    provenance = target.with_suffix(".json")
    meta = json.loads(provenance.read_text())
    runs = _run_dirs(chosen.parent, selection)
    meta.update({"runs": len(runs), "selection": selection, "selection_command": command})
    write_json(provenance, meta)
    write_csv(target.with_suffix(".runs.csv"), runs_metrics(runs))
    return target


def _run_dirs(run_dir: Path, selection: dict | None) -> list[Path]:
    """The runs the shipped one was selected from: the selection's ``runs`` where it lists them
    (runs whose policy was not kept among them), else its policies' folders."""
    if selection is None:
        return [run_dir]
    return [Path(r) for r in selection.get("runs") or [Path(p).parent for p in selection["policies"] if p is not None]]


def runs_metrics(run_dirs: list[Path]) -> list[dict]:
    """Every run's test points in one table with a ``run`` column (the training-curves figure
    draws the median and the min-max band over the runs)."""
    rows = []
    for k, run_dir in enumerate(run_dirs):
        with open(Path(run_dir) / "metrics.csv", newline="") as f:
            rows += [{"run": k, **row} for row in csv.DictReader(f)]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description="ship a trained run as a named controller")
    parser.add_argument("run_dir", nargs="?", help="the run to ship (not with --reselect)")
    parser.add_argument("name", choices=LEARNED)
    parser.add_argument("--command", required=True, help="the command that trained it (with --reselect: the commands "
                        "that made the runs and selected among them)")
    parser.add_argument("--reselect", action="store_true", help="the selection chose the shipped policy again: keep it "
                        "and record the new selection and every run's curve")
    parser.add_argument("--reflown", action="store_true", help="fly the shipped policy with other --integral-* or "
                        "--symmetry (no RUN_DIR; the tensors and the training provenance stay)")
    parser.add_argument("--selection", default=None, help="selection.json of a multi-run training (RUN_DIR: the selected run)")
    for field, what in (("radius", "R (m)"), ("limit", "L (m)"), ("gain", "K (1/s)"),
                        ("speed", "speed condition S (m/s: it accumulates only while the observed speed is within S)")):
        parser.add_argument(f"--integral-{field}", type=float, default=None,
                            help=f"fly the policy with the position integral's {what} instead of quadrl.policy.integral's")
    parser.add_argument("--symmetry", choices=SYMMETRIES, default=None,
                        help="fly the policy averaged with its mirror image under this symmetry (quadrl.policy.symmetry)")
    parser.add_argument("--motor-allocation", action="store_true",
                        help="fly the policy with the motor allocation (quadrl.policy.allocation; its K, T, G, F unless "
                             "--allocation-* give others)")
    for field, key, what in (("gain", "gain_per_s", "K (1/s)"), ("average", "average_s", "T (s)"),
                             ("gate", "rate_gate", "G (rad/s)"), ("floor", "floor", "F"),
                             ("band", "band", "dead band on the applied deficit (0: none)")):
        parser.add_argument(f"--allocation-{field}", dest=f"allocation_{key}", type=float, default=None,
                            help=f"the motor allocation's {what} instead of quadrl.policy.allocation's (implies --motor-allocation)")
    parser.add_argument("--allocation-yaw-free", dest="allocation_yaw_free", action="store_const", const=True, default=None,
                        help="the motor allocation with the yaw pattern taken out of its excess (implies --motor-allocation)")
    args = parser.parse_args()
    if args.reselect and args.reflown:
        parser.error("--reselect and --reflown are two things: one at a time")
    if ((args.reselect or args.reflown) == (args.run_dir is not None)) or (args.reselect and not args.selection):
        parser.error("give RUN_DIR to ship a run, or --reselect with --selection, or --reflown (and no RUN_DIR)")
    try:
        selection = json.loads(Path(args.selection).read_text()) if args.selection else None
        given = {f"{k}_{unit}": v for k, unit, v in (("radius", "m", args.integral_radius), ("limit", "m", args.integral_limit),
                                                    ("gain", "per_s", args.integral_gain),
                                                    ("speed", "m_s", args.integral_speed)) if v is not None}
        allocation = {key: getattr(args, f"allocation_{key}")
                      for key in ("gain_per_s", "average_s", "rate_gate", "floor", "band", "yaw_free")
                      if getattr(args, f"allocation_{key}") is not None}
        allocated = allocation if (allocation or args.motor_allocation) else None
        if (given or args.symmetry or allocated is not None) and args.reselect:
            parser.error("--integral-*, --symmetry and --motor-allocation ship a run (RUN_DIR), not with --reselect")
        if args.reflown:
            print(reflown(args.name, args.command, given, args.symmetry, allocated))
            return
        integral = IntegralSettings(**given) if given else None
        if args.reselect:
            print(reselect(args.name, selection, args.command))
        else:
            print(ship(args.run_dir, args.name, args.command, selection, integral, args.symmetry,
                       None if allocated is None else AllocationSettings(**allocated)))
    except (ValueError, OSError) as err:  # an unfinished run, a foreign policy, a missing file: one line
        parser.exit(2, f"ship: {err}\n")


if __name__ == "__main__":
    main()
