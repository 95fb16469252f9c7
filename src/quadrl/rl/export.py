"""Ship a trained run as a named controller: copy its ``policy.pt`` into
``quadrl/data/policies/NAME.pt`` and write ``NAME.json`` beside it with the run's provenance
(preset and its values, seed, episodes, steps, wall time, commit, command) and, when given, the
evaluation summaries that justify it.

    .venv/bin/python -m quadrl.rl.export RUN_DIR NAME --command "quadrl train ..."
"""

from __future__ import annotations

import argparse
import csv
import shutil
from dataclasses import asdict
from pathlib import Path

import torch

from quadrl.controllers.learned import shipped_policy_path
from quadrl.io import write_json
from quadrl.rl.train import load_checkpoint
from quadrl.tune.cmaes import _git_commit


def ship(run_dir: str | Path, name: str, command: str, selection: dict | None = None) -> Path:
    run_dir = Path(run_dir)
    policy = run_dir / "policy.pt"
    if not policy.exists():
        raise ValueError(f"{policy} does not exist: the run has not finished")
    saved = torch.load(policy, weights_only=False)
    state, config = load_checkpoint(run_dir / "checkpoint.pt")
    target = shipped_policy_path(name)
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(policy, target)
    with open(run_dir / "metrics.csv", newline="") as f:
        curve = list(csv.DictReader(f))
    meta = {
        "controller": saved["controller"], "preset": saved["preset"], "sac": asdict(config.sac), "seed": saved["seed"],
        "episodes": state.episodes, "env_steps": state.env_steps, "gradient_steps": state.gradient_steps,
        "wall_time_s": state.wall_time_s, "commit": _git_commit(), "command": command,
        "runs": 1 if selection is None else len(selection["policies"]), "selection": selection,
        "last_test_point": curve[-1] if curve else None,
    }
    write_json(target.with_suffix(".json"), meta)
    shutil.copyfile(run_dir / "metrics.csv", target.with_suffix(".metrics.csv"))
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description="ship a trained run as a named controller")
    parser.add_argument("run_dir")
    parser.add_argument("name", choices=("fully-learned", "fixed", "cascade"))
    parser.add_argument("--command", required=True, help="the command that trained it")
    args = parser.parse_args()
    print(ship(args.run_dir, args.name, args.command))


if __name__ == "__main__":
    main()
