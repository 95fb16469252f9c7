"""``quadrl reproduce``'s section "Beyond the paper: robustness" (SPEC 10): the robustness suite
for every shipped controller and RAPTOR, the fixed-vehicle policy against the randomized one
along every axis, and the waypoint and payload experiments on the agile vehicle sets at 100 Hz.

Writes under ``out``: ``stress/`` (as ``quadrl stress``, resumable job by job),
``experiments/CONTROLLER/agile-{waypoint,payload}/`` and ``tables/{agile,stress,randomization}.csv``.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path

from quadrl.envs.tasks import TASKS
from quadrl.eval.protocol import EvaluationConfig, evaluate
from quadrl.eval.separation import HARDEST, MARGIN, separation_rows
from quadrl.eval.stress import AXES, StressConfig, stress
from quadrl.report import document
from quadrl.report.stress_figure import LABELS

STRESS_TESTS = 50
"""Tests per controller, axis and level in ``quadrl reproduce`` [chosen: a Wilson interval of at
most +-14 points, in about a minute on two cores; ``quadrl stress`` runs 200 by default]."""


@dataclass(frozen=True)
class AgileExperiment:
    name: str
    task: str
    vehicles: str
    disturbances: bool
    title: str


AGILE_EXPERIMENTS = (
    AgileExperiment("agile-waypoint", "waypoint", TASKS["waypoint"].agile_vehicles, False, "waypoint, agile vehicles, 100 Hz"),
    AgileExperiment("agile-payload", "payload", TASKS["payload"].agile_vehicles, True,
                    "payload course with disturbances, agile vehicles, 100 Hz"),
)


def robustness_controllers(controllers: tuple[str, ...]) -> tuple[str, ...]:
    """The report's controllers plus RAPTOR where its extra is installed."""
    from quadrl.controllers.raptor import raptor_available

    return tuple(controllers) + (("raptor",) if raptor_available() and "raptor" not in controllers else ())


def _fingerprint(config, name: str) -> str:
    if name == "raptor":
        from quadrl.controllers import shipped_files

        (blob,) = shipped_files("raptor")
        return hashlib.sha256(blob.read_bytes()).hexdigest()[:16]
    from quadrl.report.experiments import fingerprint

    return fingerprint(config, name)


def _load_controller(config, name: str):
    if name == "raptor":
        from quadrl import controllers

        return controllers.load("raptor")
    return config.load(name)


def run_agile(config, names: tuple[str, ...], out: Path, *, resume: bool = False) -> dict:
    """Every controller on the agile experiments (the paper's protocol); ``(controller,
    experiment) -> summary``."""
    from quadrl.report.experiments import _load, _save

    summaries = {}
    for name in names:
        controller = None
        for exp in AGILE_EXPERIMENTS:
            evaluation = EvaluationConfig(task=exp.task, vehicles=exp.vehicles, disturbances=exp.disturbances,
                                          successes=config.successes, max_tests=config.max_tests,
                                          batch_size=config.batch_size, seed=config.seed)
            folder = out / "experiments" / name / exp.name
            print_ = _fingerprint(config, name)
            result = _load(folder, name, evaluation, print_) if resume else None
            if result is None:
                controller = controller or _load_controller(config, name)
                result = evaluate(controller, evaluation, progress=False)
                result.summary.update(experiment=exp.name, fingerprint=print_)
                _save(folder, result)
            summaries[(name, exp.name)] = result.summary
    return summaries


def agile_rows(summaries: dict) -> list[dict]:
    rows = []
    for (name, experiment), s in summaries.items():
        if experiment == "agile-waypoint":
            detail = (f"settling {s['settling_time_mean']:.2f} s, error {s['horizontal_error_mean']:.3f} / "
                      f"{s['vertical_error_mean']:.3f} m" if s["successes"] else "-")
        else:
            detail = f"completion {s['completion_time_mean']:.2f} ± {s['completion_time_ci95']:.2f} s" if s["successes"] > 1 else "-"
        rows.append({"controller": LABELS.get(name, name), "experiment": experiment,
                     "success rate": f"{s['success_rate']:.1%} ({s['successes']} of {s['tests']})", "detail": detail})
    return rows


def stress_rows(rows: list[dict], thresholds: dict) -> list[dict]:
    """One row per controller and axis: the success rate at every level, and where it falls
    below 90% and 50%."""
    out = []
    for name in dict.fromkeys(r["controller"] for r in rows):
        for axis in dict.fromkeys(r["axis"] for r in rows):
            sel = [r for r in rows if r["controller"] == name and r["axis"] == axis]
            t = thresholds.get(name, {}).get(axis, {})

            def level(v):
                return "never" if v is None else f"{v:g}"

            out.append({"controller": LABELS.get(name, name), "axis": axis,
                        "success by level": "  ".join(f"{r['level']:g}: {r['success_rate']:.0%}" for r in sel),
                        "below 90% from": level(t.get("below_90")), "below 50% from": level(t.get("below_50"))})
    return out


def randomization_rows(rows: list[dict]) -> list[dict]:
    """The fixed-vehicle policy against the domain-randomized one at every level: where does
    randomization pay? (paired tests; "yes" where the intervals do not overlap)."""
    by = {(r["controller"], r["axis"], r["level"]): r for r in rows}
    out = []
    for (name, axis, level), r in by.items():
        if name != "fully-learned" or ("fixed", axis, level) not in by:
            continue
        f = by[("fixed", axis, level)]
        separated = r["ci_low"] > f["ci_high"] or f["ci_low"] > r["ci_high"]
        better = "randomized" if r["success_rate"] > f["success_rate"] else "fixed" if f["success_rate"] > r["success_rate"] else "tie"
        out.append({"axis": axis, "level": f"{level:g}", "fully learned": f"{r['success_rate']:.0%}",
                    "fixed vehicle": f"{f['success_rate']:.0%}",
                    "difference": f"{(r['success_rate'] - f['success_rate']) * 100:+.0f} pp",
                    "intervals apart": f"yes, {better}" if separated else "no"})
    return out


SUITE_FOLDER = "stress-suite"
"""Where the section's stress suite runs under ``--out``: apart from ``results/stress``, where
``quadrl stress`` writes by default, so that neither command replaces the other's results
(``quadrl reproduce`` after ``quadrl stress`` used to replace its 200-test run with its own 50)."""


def run_robustness(config, out: str | Path, *, progress: bool = True, resume: bool = False,
                   stress_tests: int = STRESS_TESTS, workers: int | None = None) -> dict:
    """Run the suite and the agile experiments; returns the rows and files of the section."""
    from quadrl.io import write_csv

    out = Path(out)
    names = robustness_controllers(config.controllers)
    suite = stress(StressConfig(controllers=names, tests=stress_tests, seed=config.seed), out / SUITE_FOLDER,
                   progress=progress, resume=resume, workers=workers, command="quadrl reproduce (robustness section)")
    agile = run_agile(config, names, out, resume=resume)
    tables = {
        "agile": agile_rows(agile),
        "stress": stress_rows(suite["rows"], suite["thresholds"]),
        "randomization": randomization_rows(suite["rows"]),
        "separation": separation_rows(suite["rows"], LABELS),
    }
    for name, rows in tables.items():
        if rows:
            write_csv(out / "tables" / f"{name}.csv", rows)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(out / SUITE_FOLDER / "stress.png", out / "figures" / "stress.png")
    return {"tables": tables, "stress_tests": stress_tests, "controllers": list(names),
            "stress_wall_time_s": suite["wall_time_s"], "agile": {f"{c}/{e}": s for (c, e), s in agile.items()},
            "thresholds": suite["thresholds"]}


def sections(robust: dict) -> list[document.Section]:
    """The report's sections for :func:`run_robustness`'s result."""
    axes = ", ".join(f"{a} ({AXES[a].description})" for a in AXES)
    n = robust["stress_tests"]
    return [
        document.Section(
            "Beyond the paper: robustness",
            f"The payload course with the paper's disturbances plus one SPEC 10 effect at a time, {n} paired tests per "
            f"controller, axis and level (the same vehicles, starts and noise for every controller and level; the first "
            f"level of each axis is the paper's condition): {axes}. Success rates exclude infeasible tests (a loaded "
            f"vehicle that cannot hover at the motor cap, a weak motor limiting all four); shaded: Wilson 95% intervals (at {n} tests, up to ±14 points). "
            f"`quadrl stress` runs the same suite with 200 tests per level.",
            robust["tables"]["stress"], [("stress.png", "Success rate against severity, one panel per axis.")]),
        *([document.Section(
            "Beyond the paper: where the other controllers part from the paper's",
            f"For each controller beside the paper's three (fully learned, cascade, pose PID), issue 13's stress criterion "
            f"on this suite: the cells, the {HARDEST} hardest levels of each axis, where its success rate is at least "
            f"{MARGIN * 100:g} points above the best of the three, and the levels where it is below the fully learned "
            f"policy's Wilson interval ({n} tests a level; `quadrl stress` at 200 tests is the one to quote; "
            f"`python -m quadrl.eval.separation STRESS_CSV`).",
            robust["tables"]["separation"])] if robust["tables"].get("separation") else []),
        document.Section(
            "Beyond the paper: where does domain randomization pay?",
            "The policy trained on the fixed vehicle against the one trained on the randomized vehicles, at every "
            "level of every axis (paired tests). \"Intervals apart\": the two Wilson intervals do not overlap.",
            robust["tables"]["randomization"]),
        document.Section(
            "Beyond the paper: agile vehicles",
            "The waypoint and payload experiments on SPEC 10's agile vehicles (separate hub and motor masses: "
            "torque-to-inertia about 55-960 rad/s², where the paper's sets sit at 6-43), at 100 Hz, with the paper's "
            "protocol. The paper's controllers were tuned and trained on sluggish vehicles at 20-40 Hz; RAPTOR was "
            "trained on vehicles like these.",
            robust["tables"]["agile"]),
    ]


def write_summary(out: Path, robust: dict) -> None:
    from quadrl.io import write_json

    write_json(out / "robustness.json", {k: v for k, v in robust.items() if k != "tables"})
