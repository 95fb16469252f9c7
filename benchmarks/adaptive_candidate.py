"""Score a candidate adaptive policy as docs/adaptive.md's rounds 14-16 score theirs: one table row.

A candidate is a ``policy.safetensors`` of ``quadrl train --controller adaptive`` (or its run
folder). It is flown as the shipped file flies (the shipped file's position integral, symmetry and motor
allocation copied onto it, :func:`quadrl.pipeline.ship.save_with`; one trained with an allocation
in its loop keeps its own), then

* ``quadrl evaluate`` on the paper's course and waypoint task and on ``agile-payload`` and
  ``agile-waypoint``, at each of ``--eval-seeds`` (1 and 2: the seeds rounds choose at);
* ``quadrl stress --seed S --controllers adaptive`` (200 tests a level), compared with the paper's
  controllers flown at the same seed (``--peers``: their run's folder, flown first where it holds
  no ``stress.csv``) by :mod:`quadrl.eval.separation`.

Every step writes into ``--out`` and is skipped where its result is already there, so an
interrupted scoring goes on where it stopped. The row: the course's success and time, the
waypoint task's horizontal error, agile-payload's time, agile-waypoint's horizontal error (each
``seed 1; seed 2``), one weak motor at 0.6 / 0.5 / 0.4 / 0.3, latency 4 / motor delay 0.85 / noise
0.2 / payload 3.5 / inertia 0.05, the criterion's cells and the levels below the fully learned policy.

    .venv/bin/python benchmarks/adaptive_candidate.py RUN_DIR --out results/score/NAME [--name NAME]
        [--peers results/stress-peers-s1] [--eval-seeds 1 2] [--stress-seed 1]

About 12 minutes on one core; pin it (``taskset -c N``, ``OMP_NUM_THREADS=1``) beside a training.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from quadrl.cli import main as quadrl
from quadrl.controllers.learned import shipped_policy_path
from quadrl.eval.separation import PEERS, read_rows, separation, with_peers_from
from quadrl.pipeline.ship import save_with
from quadrl.policy.file import load_policy

EVALUATIONS = (("course", "payload", None), ("waypoint", "waypoint", None),
               ("agile-payload", "payload", "agile-payload"), ("agile-waypoint", "waypoint", "agile-waypoint"))
"""(name, task, vehicle set) of the evaluations a candidate flies."""
WEAK_MOTOR = (0.6, 0.5, 0.4, 0.3, 0.25, 0.2)
"""The weak-motor levels of the row [chosen: the motor_fault ladder from 0.6 on, where rounds 14-19 differ]."""
HISTORY_CELLS = (("latency", 4.0), ("motor_delay", 0.85), ("noise", 0.2), ("payload", 3.5), ("inertia_scale", 0.05))
"""Stress levels of the row [chosen: where the history flies what the paper's controllers cannot, and a
teacher's style has cost it (docs/adaptive.md, rounds 14-16)]."""


def flown_copy(policy: Path, target: Path) -> Path:
    """``policy`` with the shipped adaptive file's position integral, symmetry and motor
    allocation, as ``target`` (a candidate trained with an allocation in its loop keeps its own)."""
    if not target.exists():
        _, shipped = load_policy(shipped_policy_path("adaptive"), "adaptive")
        _, own = load_policy(policy, "adaptive")
        flown = {k: shipped[k] for k in ("position_integral", "symmetry", "motor_allocation") if k in shipped}
        if own.get("motor_allocation") is not None:
            flown["motor_allocation"] = own["motor_allocation"]
        target.parent.mkdir(parents=True, exist_ok=True)
        save_with(policy, "adaptive", flown, target)
    return target


def evaluate(policy: Path, task: str, vehicles: str | None, seed: int, out: Path) -> dict:
    """The ``summary.json`` of ``quadrl evaluate`` for this flight, flown where it is missing."""
    if not (out / "summary.json").exists():
        argv = ["evaluate", "--controller", "adaptive", "--policy", str(policy), "--task", task, "--seed", str(seed),
                "--out", str(out), "--quiet"]
        if vehicles is not None:
            argv += ["--vehicles", vehicles]
        if quadrl(argv) != 0:
            raise SystemExit(f"quadrl {' '.join(argv)} failed")
    return json.loads((out / "summary.json").read_text())


def stress(argv: list[str], out: Path) -> Path:
    """The ``stress.csv`` of ``quadrl stress ARGV --out OUT``, flown (resumed) where it is missing."""
    if not (out / "stress.csv").exists():
        argv = ["stress", *argv, "--out", str(out), "--workers", "1", "--quiet"]
        if quadrl([*argv, "--resume"] if out.exists() else argv) != 0:
            raise SystemExit(f"quadrl {' '.join(argv)} failed")
    return out / "stress.csv"


def _rates(rows: list[dict], controller: str) -> dict[tuple[str, float], float]:
    return {(r["axis"], float(r["level"])): float(r["success_rate"]) for r in rows if r["controller"] == controller}


def score(policy: Path, out: Path, peers: Path, eval_seeds: list[int], stress_seed: int) -> dict:
    """Every figure of the row, as a dict (written to ``out/score.json``)."""
    flown = flown_copy(policy, out / "flown.safetensors")
    summaries = {name: [evaluate(flown, task, vehicles, seed, out / f"{name}-s{seed}") for seed in eval_seeds]
                 for name, task, vehicles in EVALUATIONS}
    peers_csv = stress(["--seed", str(stress_seed), "--controllers", *PEERS], peers)
    mine_csv = stress(["--seed", str(stress_seed), "--controllers", "adaptive", "--policy", str(flown)], out / f"stress-s{stress_seed}")
    rows = with_peers_from(read_rows(mine_csv), mine_csv, peers_csv)
    result = separation(rows, "adaptive")
    rates, reference = _rates(rows, "adaptive"), _rates(rows, "fully-learned")
    figures = {
        "policy": str(policy),
        "evaluations": {name: [{k: s[k] for k in ("success_rate", "completion_time_mean", "horizontal_error_mean", "vertical_error_mean")}
                               for s in runs] for name, runs in summaries.items()},
        "weak_motor": {f"{f:g}": rates.get(("motor_fault", f)) for f in WEAK_MOTOR},
        "weak_motor_fully_learned": {f"{f:g}": reference.get(("motor_fault", f)) for f in WEAK_MOTOR},
        "history_cells": {f"{axis} {level:g}": rates.get((axis, level)) for axis, level in HISTORY_CELLS},
        "criterion": result["met"], "cells_total": result["cells_total"],
        "cells_met": [f"{c['axis']} {c['level']:g}" for c in result["cells"] if c["met"]],
        "below_fully_learned": [f"{b['axis']} {b['level']:g}" for b in result["below_reference"]],
    }
    (out / "score.json").write_text(json.dumps(figures, indent=2) + "\n")
    return figures


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}".removesuffix(".0")


def table_row(name: str, f: dict) -> str:
    """The markdown row of docs/adaptive.md's round tables."""
    ev = f["evaluations"]
    course = "; ".join(f"{_pct(s['success_rate'])}%, {s['completion_time_mean']:.2f} s" for s in ev["course"])
    metres = lambda key, runs: "; ".join(f"{s[key]:.3f}" for s in runs) + " m"
    seconds = "; ".join(f"{s['completion_time_mean']:.2f}" for s in ev["agile-payload"]) + " s"
    weak = " / ".join(_pct(v) for v in f["weak_motor"].values()) + "%"
    history = " / ".join(_pct(v) for v in f["history_cells"].values()) + "%"
    below = "; ".join(b.split()[-1] if b.startswith("motor_fault") else b for b in f["below_fully_learned"]) or "none"
    return (f"| {name} | {course} | {metres('horizontal_error_mean', ev['waypoint'])} | {seconds} | "
            f"{metres('horizontal_error_mean', ev['agile-waypoint'])} | {weak} | {history} | {f['criterion']} | {below} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("candidate", type=Path, help="a policy.safetensors of `quadrl train --controller adaptive`, or its run folder")
    parser.add_argument("--out", type=Path, required=True, help="folder for the flights and score.json (resumed where it holds them)")
    parser.add_argument("--name", help="the row's first cell (default: the candidate's folder name)")
    parser.add_argument("--peers", type=Path, help="the paper's controllers' `quadrl stress` folder at --stress-seed "
                        "(flown there first where it holds no stress.csv; default results/stress-peers-sSEED)")
    parser.add_argument("--eval-seeds", type=int, nargs="+", default=[1, 2], help="seeds of the evaluations (default 1 2)")
    parser.add_argument("--stress-seed", type=int, default=1, help="seed of the stress suite (default 1)")
    args = parser.parse_args()
    policy = args.candidate / "policy.safetensors" if args.candidate.is_dir() else args.candidate
    if not policy.is_file():
        parser.exit(2, f"error: {policy} does not exist; give a policy.safetensors of `quadrl train --controller adaptive` or its run folder\n")
    peers = args.peers or Path(f"results/stress-peers-s{args.stress_seed}")
    figures = score(policy, args.out, peers, args.eval_seeds, args.stress_seed)
    row = table_row(args.name or policy.parent.name, figures)
    (args.out / "row.md").write_text(row + "\n")
    print(row)
    print("cells:", ", ".join(figures["cells_met"]))


if __name__ == "__main__":
    main()
