"""Ship a trained run as a named controller: copy its ``policy.safetensors`` into
``quadrl/data/policies/NAME.safetensors`` (checked with :func:`quadrl.policy.file.load_policy`
first) and write ``NAME.json`` beside it with the run's provenance
(preset and its values, seed, episodes, steps, wall time, commit, command) and, when given, the
selection that chose it; ``NAME.metrics.csv`` holds the shipped run's training curve and
``NAME.runs.csv`` those of every run it was selected from.

    .venv/bin/python -m quadrl.pipeline.ship RUN_DIR NAME --command "quadrl train ..." [--selection SELECTION_JSON]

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

from quadrl.controllers.learned import LEARNED, shipped_policy_path
from quadrl.io import git_commit, write_csv, write_json
from quadrl.policy.file import load_policy
from quadrl.rl.train import CHECKPOINT, POLICY, load_checkpoint


def ship(run_dir: str | Path, name: str, command: str, selection: dict | None = None) -> Path:
    run_dir = Path(run_dir)
    policy = run_dir / POLICY
    if not policy.exists():
        raise ValueError(f"{policy} does not exist: the run has not finished")
    _, saved = load_policy(policy, name)
    state, config = load_checkpoint(run_dir / CHECKPOINT)
    target = shipped_policy_path(name)
    target.parent.mkdir(parents=True, exist_ok=True)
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
    write_json(target.with_suffix(".json"), meta)
    shutil.copyfile(run_dir / "metrics.csv", target.with_suffix(".metrics.csv"))
    write_csv(target.with_suffix(".runs.csv"), runs_metrics(_run_dirs(run_dir, selection)))
    return target


def _run_dirs(run_dir: Path, selection: dict | None) -> list[Path]:
    """The runs the shipped one was selected from: the selection's ``runs`` where it lists them
    (runs whose policy was not kept among them), else its policies' folders."""
    if selection is None:
        return [run_dir]
    return [Path(r) for r in selection.get("runs") or [Path(p).parent for p in selection["policies"]]]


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
    parser.add_argument("run_dir")
    parser.add_argument("name", choices=LEARNED)
    parser.add_argument("--command", required=True, help="the command that trained it")
    parser.add_argument("--selection", default=None, help="selection.json of a multi-run training (RUN_DIR: the selected run)")
    args = parser.parse_args()
    try:
        selection = json.loads(Path(args.selection).read_text()) if args.selection else None
        print(ship(args.run_dir, args.name, args.command, selection))
    except (ValueError, OSError) as err:  # an unfinished run, a foreign policy, a missing file: one line
        parser.exit(2, f"ship: {err}\n")


if __name__ == "__main__":
    main()
