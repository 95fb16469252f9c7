"""The paper's selection among independent training runs (:func:`quadrl.rl.runs.run_all`): the
run with the best payload-course success on a selection set of vehicles, reported on a separate
set [paper 5, SPEC 7]. ``quadrl train --runs N`` selects among its own runs; this module's command
selects among the run folders of several trainings (runs added later under other seeds, for
example), numbered in the order given:

    .venv/bin/python -m quadrl.pipeline.selection CONTROLLER RUN_DIR [RUN_DIR ...] --out DIR

A folder with a ``metrics.csv`` but no policy file (a run whose curve was kept and whose policy
was not) keeps its number and its curve, with no selection score; the summary's ``runs`` lists
the folders, and :func:`quadrl.pipeline.ship.ship` draws ``NAME.runs.csv`` from them.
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
SELECTION_INTEGRAL = False
"""Whether the runs fly the selection and report sets with the position integral [chosen: no.
The paper's selection picks among the networks as the paper flies them; the integral is ours and
is added in flight (README, deviation 20). Every shipped policy was selected so, and the scores
of earlier rounds stay comparable with new runs'.]"""


def best_run(success_rates: list[float | None], completion_times: list[float]) -> int:
    """The paper's rule, the best success rate; a tie goes to the shorter mean completion time
    (``inf`` where a run never succeeded), then to the first run. A run without a score (None:
    its policy was not kept) is never chosen."""
    scored = [k for k in range(len(success_rates)) if success_rates[k] is not None]
    if not scored:
        raise ValueError("selection: no run has a policy to fly")
    return max(scored, key=lambda k: (success_rates[k], -completion_times[k], -k))


def select_best(controller: str, policies: list[str | None], *, tests: int = 100, out: str | Path | None = None,
                runs: list[str] | None = None) -> dict:
    """Fly each policy on the same ``tests`` payload-course vehicles (selection set), keep the
    best (highest success rate; ties to the shorter mean completion time), and report it on
    ``tests`` other vehicles. Returns (and writes) the selection summary. A None policy (a run
    whose policy was not kept) keeps its place with no score; ``runs``: the run folders, in the
    same order, recorded in the summary."""
    scores, times = [], []
    for path in policies:
        if path is None:
            scores.append(None)
            times.append(float("inf"))
            continue
        result = evaluate(LearnedController(controller, path, integral=SELECTION_INTEGRAL), EvaluationConfig(task="payload", successes=tests, max_tests=tests, seed=SELECTION_SEED), progress=False)
        scores.append(result.summary["success_rate"])
        completion = result.summary["completion_time_mean"]
        times.append(completion if completion == completion else float("inf"))  # NaN: no success at all
    best = best_run(scores, times)
    report = evaluate(LearnedController(controller, policies[best], integral=SELECTION_INTEGRAL), EvaluationConfig(task="payload", successes=tests, max_tests=tests, seed=REPORT_SEED), progress=False)
    summary = {
        "controller": controller, "policies": policies, "selection_success_rate": scores,
        "selection_completion_time": times, "selected": best, "integral": SELECTION_INTEGRAL,
        "selected_policy": policies[best], "selection_seed": SELECTION_SEED, "report_seed": REPORT_SEED,
        "report_success_rate": report.summary["success_rate"], "report": report.summary,
    }
    if runs is not None:
        summary["runs"] = [str(r) for r in runs]
    if out is not None:
        write_json(Path(out) / "selection.json", summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    from quadrl.controllers.learned import LEARNED
    from quadrl.rl.train import POLICY

    parser = argparse.ArgumentParser(description="the paper's selection among training runs (writes DIR/selection.json)")
    parser.add_argument("controller", choices=LEARNED)
    parser.add_argument("runs", nargs="+", help="run folders (metrics.csv, and policy.safetensors where it was kept), "
                        "numbered in this order")
    parser.add_argument("--out", required=True, help="folder for selection.json")
    args = parser.parse_args(argv)
    try:
        for run in args.runs:
            if not (Path(run) / "metrics.csv").is_file():
                raise ValueError(f"run folder {run} has no metrics.csv: not a training run")
        policies = [str(Path(run) / POLICY) if (Path(run) / POLICY).exists() else None for run in args.runs]
        summary = select_best(args.controller, policies, out=args.out, runs=args.runs)
    except ValueError as err:  # a foreign or broken policy file, a folder that is no run: its one line
        parser.exit(2, f"selection: {err}\n")
    for k, (run, rate) in enumerate(zip(args.runs, summary["selection_success_rate"])):
        score = "no policy" if rate is None else f"{rate:.1%}"
        print(f"{k}: {score}  {run}{'  selected' if k == summary['selected'] else ''}")
    print(f"report set: {summary['report_success_rate']:.1%}; wrote {Path(args.out) / 'selection.json'}")


if __name__ == "__main__":
    main()
