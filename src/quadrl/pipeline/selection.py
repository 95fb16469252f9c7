"""The paper's selection among independent training runs (:func:`quadrl.rl.runs.run_all`): the
run with the best payload-course success on a selection set of vehicles, reported on a separate
set [paper 5, SPEC 7]. ``quadrl train --runs N`` selects among its own runs; this module's command
selects among policies of several trainings (runs added later under other seeds, for example):

    .venv/bin/python -m quadrl.pipeline.selection CONTROLLER POLICY [POLICY ...] --out DIR
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadrl.controllers.learned import LearnedController
from quadrl.eval.protocol import EvaluationConfig, evaluate
from quadrl.io import write_json

SELECTION_SEED = 7_000
"""Seed of the selection set of payload-course vehicles [chosen]."""
REPORT_SEED = 8_000
"""Seed of the separate set the selected run is reported on [chosen]."""


def best_run(success_rates: list[float], completion_times: list[float]) -> int:
    """The paper's rule, the best success rate; a tie goes to the shorter mean completion time
    (``inf`` where a run never succeeded), then to the first run."""
    return max(range(len(success_rates)), key=lambda k: (success_rates[k], -completion_times[k], -k))


def select_best(controller: str, policies: list[str], *, tests: int = 100, out: str | Path | None = None) -> dict:
    """Fly each policy on the same ``tests`` payload-course vehicles (selection set), keep the
    best (highest success rate; ties to the shorter mean completion time), and report it on
    ``tests`` other vehicles. Returns (and writes) the selection summary."""
    scores, times = [], []
    for path in policies:
        result = evaluate(LearnedController(controller, path), EvaluationConfig(task="payload", successes=tests, max_tests=tests, seed=SELECTION_SEED), progress=False)
        scores.append(result.summary["success_rate"])
        completion = result.summary["completion_time_mean"]
        times.append(completion if completion == completion else float("inf"))  # NaN: no success at all
    best = best_run(scores, times)
    report = evaluate(LearnedController(controller, policies[best]), EvaluationConfig(task="payload", successes=tests, max_tests=tests, seed=REPORT_SEED), progress=False)
    summary = {
        "controller": controller, "policies": policies, "selection_success_rate": scores,
        "selection_completion_time": times, "selected": best,
        "selected_policy": policies[best], "selection_seed": SELECTION_SEED, "report_seed": REPORT_SEED,
        "report_success_rate": report.summary["success_rate"], "report": report.summary,
    }
    if out is not None:
        write_json(Path(out) / "selection.json", summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    from quadrl.controllers.learned import LEARNED

    parser = argparse.ArgumentParser(description="the paper's selection among trained policies (writes DIR/selection.json)")
    parser.add_argument("controller", choices=LEARNED)
    parser.add_argument("policies", nargs="+", help="policy files, in the order their runs are numbered")
    parser.add_argument("--out", required=True, help="folder for selection.json")
    args = parser.parse_args(argv)
    try:
        summary = select_best(args.controller, args.policies, out=args.out)
    except ValueError as err:  # a missing, empty or foreign policy file: its one line
        parser.exit(2, f"selection: {err}\n")
    for k, (path, rate) in enumerate(zip(args.policies, summary["selection_success_rate"])):
        print(f"{k}: {rate:.1%}  {path}{'  selected' if k == summary['selected'] else ''}")
    print(f"report set: {summary['report_success_rate']:.1%}; wrote {Path(args.out) / 'selection.json'}")


if __name__ == "__main__":
    main()
