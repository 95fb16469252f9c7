"""``quadrl reproduce``: every experiment of the paper with the shipped controllers (or freshly
re-tuned and re-trained ones), the tables beside the paper's, the figures and the report.

Writes, under ``out`` (default ``results/``)::

    experiments/CONTROLLER/EXPERIMENT/{tests.csv,summary.json}   one row per test; the summary
    experiments/CONTROLLER/EXPERIMENT/trajectories.npz           waypoint and payload: every flight
    experiments/CONTROLLER/map-EXPERIMENT/...                    the success-map sweeps
    tables/{waypoint,payload,waypoint-disturbed,payload-undisturbed,failures}.csv
    tables/{stress,randomization,agile}.csv, stress-suite/...      the robustness section (SPEC 10)
    figures/*.png
    report.md, report.html (self-contained), reproduce.json (what ran, how long, which commit)

The same seed and budget give the same numbers: every test is seeded from ``(seed, k)`` and the
controllers act deterministically.
"""

from __future__ import annotations

import csv
import io
import json
import math
import platform
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, replace
from pathlib import Path


from quadrl import __version__
from quadrl.controllers.learned import PAPER_LEARNED, shipped_policy_path
from quadrl.controllers.pose_pid import DEFAULT_POSE_GAINS, DEFAULT_VELOCITY_GAINS
from quadrl.io import (
    atomic_write_bytes,
    atomic_write_text,
    git_commit,
    write_csv,
    write_json,
)
from quadrl.report import document, figures, paper, tables
from quadrl.report.experiments import (
    EXPERIMENTS,
    LABELS,
    ReproduceConfig,
    Results,
    damaged_job,
    run_experiments,
)

FIGURE_DPI = 110


def read_training_runs(metrics_files: list[Path]) -> list[list[dict]]:
    """The metrics rows of each run (``metrics.csv`` files, or one ``runs.csv`` with a ``run``
    column holding several)."""
    runs: list[list[dict]] = []
    for path in metrics_files:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        if rows and "run" in rows[0]:
            grouped = defaultdict(list)
            for row in rows:
                grouped[row["run"]].append(row)
            runs += [grouped[k] for k in sorted(grouped, key=int)]
        elif rows:
            runs.append(rows)
    return runs


def shipped_training_files(name: str) -> list[Path]:
    """The shipped curves of a learned controller: every run's (``NAME.runs.csv``) where the
    shipped policy was selected from several, else the selected run's."""
    base = shipped_policy_path(name)
    for candidate in (base.with_suffix(".runs.csv"), base.with_suffix(".metrics.csv")):
        if candidate.exists():
            return [candidate]
    return []


def _save(fig, path: Path) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=FIGURE_DPI)
    atomic_write_bytes(path, buffer.getvalue())
    return path.name


def tuning_logs(config: ReproduceConfig) -> dict[str, Path]:
    """The CMA-ES logs (``*.log.csv`` beside the gains files) of the pose PID the experiments fly
    and of the velocity PID under the shipped cascade, where they exist."""
    from quadrl.controllers.gains import gains_path

    logs = {}
    if "pose-pid" in config.controllers:
        logs["pose PID"] = gains_path(config.pose_gains or DEFAULT_POSE_GAINS).with_suffix(".log.csv")
    if "cascade" in config.controllers and "cascade" not in config.policies:
        logs["velocity PID (cascade)"] = gains_path(DEFAULT_VELOCITY_GAINS).with_suffix(".log.csv")
    return {label: path for label, path in logs.items() if path.exists()}


def make_figures(results: Results, curves: dict[str, list[list[dict]]], folder: Path,
                 logs: dict[str, Path] | None = None, adaptive_runs: list[list[dict]] | None = None,
                 adaptive_warm_start: dict | None = None) -> dict[str, tuple[str, str]]:
    """Draw every figure the data allows; returns ``key -> (file name, caption)``. ``adaptive_warm_start``:
    the ``warm_start`` record of the policy whose curve ``adaptive_runs`` is (its caption says so)."""
    made = {}
    band = f"Symlog axis: linear within ±{figures.LINEAR_WITHIN:g} (dashed red lines), logarithmic outside."
    for experiment in ("waypoint", "payload"):
        if any(name == experiment for _, name in results.maps):
            made[f"maps-{experiment}"] = (_save(figures.success_maps(results, experiment), folder / f"success-maps-{experiment}.png"),
                                         f"Success rate over propeller diameter and mass, {experiment} "
                                         f"{'experiment' if experiment == 'waypoint' else 'course with disturbances'}.")
    if any(r.trajectories for (c, e), r in results.experiments.items() if e == "waypoint"):
        made["position"] = (_save(figures.waypoint_position(results), folder / "waypoint-position.png"),
                            f"Position over time of the successful waypoint flights (target at the origin). {band}")
        made["attitude"] = (_save(figures.waypoint_attitude(results), folder / "waypoint-attitude.png"),
                            f"Roll, pitch and yaw over time of the successful waypoint flights. {band}")
    if any(curves.values()):
        made["training"] = (_save(figures.training_curves(curves), folder / "training-curves.png"),
                            "Training curves of the learned controllers (median over the runs, min-max band); the "
                            "dotted lines mark the last test point of the random warm-up.")
    if adaptive_runs and any(adaptive_runs):
        made["training-adaptive"] = (_save(figures.adaptive_training_curves(adaptive_runs), folder / "training-curves-adaptive.png"),
                                     "Test points of the adaptive controller's training against the transitions collected, on "
                                     "its own three-leg training course (16 test vehicles of each family, so each point is noisy)."
                                     + (f" The run was a warm start: it began at the actor of {adaptive_warm_start['policy']} "
                                        f"(SHA-256 {str(adaptive_warm_start['sha256'])[:12]}...), not a random one, so its curve starts "
                                        "where that policy's training ended." if adaptive_warm_start else ""))
    if any(r.trajectories for (c, e), r in results.experiments.items() if e == "payload"):
        for plane in ("xy", "xz"):
            made[f"heatmap-{plane}"] = (_save(figures.payload_heatmaps(results, plane), folder / f"payload-heatmap-{plane}.png"),
                                        f"Payload course routes, {'seen from above' if plane == 'xy' else 'seen from the side'}: "
                                        "the successful flights (top row, as the paper draws them) and the failed ones apart "
                                        "(bottom row).")
    comparison = tuple(e.name for e in EXPERIMENTS)
    if any(c == "fixed" for c, _ in results.experiments):
        made["fixed"] = (_save(figures.fixed_vs_randomized(results, comparison), folder / "fixed-vs-randomized.png"),
                         "Left: success rates of the policy trained on the fixed vehicle and of the domain-randomized "
                         "one (axis zoomed to the data). Right: the paper's fixed-vehicle result (runs of 10 that "
                         "complete the payload course) beside our fixed-vehicle policy's success rate.")
    if logs:
        made["tuning"] = (_save(figures.tuning_curves(logs), folder / "tuning-curves.png"),
                          "CMA-ES tuning of the shipped PID gains: best fitness so far and population median per iteration.")
    return made


def _provenance(config: ReproduceConfig) -> list[tuple[str, str]]:
    """One line per controller: where its policy or gains came from."""
    lines = []
    for name in config.controllers:
        if name == "pose-pid":
            lines.append((LABELS[name], f"gains `{config.pose_gains or 'tuned-pose (shipped)'}`"))
            continue
        policy = Path(config.policies.get(name) or shipped_policy_path(name))
        meta_file = policy.with_suffix(".json")
        if meta_file.exists():
            meta = json.loads(meta_file.read_text())
            lines.append((LABELS[name], f"`{policy.name}`: preset {meta.get('preset')}, best of {meta.get('runs', 1)} run(s), "
                                        f"{meta.get('episodes')} episodes, {meta.get('wall_time_s', 0) / 60:.0f} min of training; "
                                        + flight_text(policy, name)))
        else:
            lines.append((LABELS[name], f"`{policy}`; " + flight_text(policy, name)))
    return lines


def flight_text(policy: Path, name: str) -> str:
    """How a learned controller flies in every experiment of the report [chosen, issue 12]: with
    the position integral, its constants those its policy file records (else the module's), and
    the mirror average where the file asks for it."""
    from quadrl.policy.file import load_policy
    from quadrl.policy.integral import IntegralSettings

    _, meta = load_policy(policy, name)
    k = IntegralSettings.from_metadata(meta, where=f"policy file {policy}")
    at_rest = "" if k.speed_m_s is None else f" and slower than {k.speed_m_s:g} m/s"
    mirror = ""
    if meta.get("symmetry"):
        from quadrl.policy.symmetry import ELEMENTS

        images = len(ELEMENTS[meta["symmetry"]])
        words = "its mirror image" if images == 1 else f"its {('two', 'three')[images - 2]} mirror images"
        mirror = f"; its network averaged with {words} ({meta['symmetry']} symmetry, quadrl.policy.symmetry)"
    return (f"flown with the position integral (the policy reads the target shifted by the integral of its position "
            f"error, K = {k.gain_per_s:g} /s within {k.radius_m:g} m{at_rest}, clipped at {k.limit_m:g} m; README "
            f"deviation 20), which removes the static policy's steady-state offset{mirror}; `quadrl evaluate "
            f"--no-integral` flies the network alone, as the paper does")


def _fixed_text(results: Results) -> str:
    published = paper.FIXED_VEHICLE_RUNS
    text = (f"The paper trained {published['runs']} runs on the fixed vehicle alone: {published['complete_disturbed']} of them complete "
            f"the payload course with disturbances, {published['complete_undisturbed']} without. ")
    parts = []
    for name in ("fixed", "fully-learned"):
        disturbed, clean = results.summary(name, "payload"), results.summary(name, "payload-undisturbed")
        if disturbed and clean:
            parts.append(f"our {LABELS[name]} policy completes {disturbed['success_rate']:.1%} of the courses with disturbances "
                         f"and {clean['success_rate']:.1%} without")
    return text + ("; ".join(parts).capitalize() + "." if parts else "")


WAYPOINT_SUCCESS_TEXT = (
    "Success is the paper's: the vehicle is still inside the 4 m box, upright, when the 12.5 s flight ends. "
    "It asks nothing of where the vehicle is then: a pose-PID flight still swinging ±0.5 m around the target "
    "counts as a success. The **precise success rate** rows are stricter [chosen]: a success whose mean "
    "distance to the target over the last second is at most 0.1 m and whose speed has settled (stays at or "
    "below 0.1 m/s) before the flight ends. The paper has no such figure.")

PAYLOAD_PRECISE_TEXT = (
    "The **precise success rate** rows are stricter [chosen]: a completed course (P reached again, within "
    "0.15 m of the noisy measurement) whose true distance to P is at most 0.1 m when it ends.")


def _settling_text(results: Results, experiment: str = "waypoint-disturbed") -> str:
    """Why the disturbed waypoint settling times sit at about 12.5 s: how many successful flights
    never settle."""
    from quadrl.envs.effects import PAPER_DISTURBANCES

    ok = [r for (c, e), result in results.experiments.items() if e == experiment for r in result.rows if r["success"]]
    if not ok:
        return ""
    never = sum(r["settling_time"] >= r["duration"] - 1e-9 for r in ok)
    effects = ", ".join(f"{k.replace('_', ' ')} {v:g}" for k, v in PAPER_DISTURBANCES.items())
    return (f"Its settling times sit at about 12.5 s because {never} of the {len(ok)} successful flights never "
            f"settle: with the paper's disturbances ({effects}) every controller keeps answering the noise of its "
            "measurements, the speed never stays at or below 0.1 m/s to the end, and such a flight's settling "
            "time is, by SPEC 8's definition, the flight's end (12.5 s). The precise success rate counts none "
            "of them, and the final errors include the vehicles' jitter.")


def _warmup_text(config: ReproduceConfig, curves: dict) -> str:
    """Why the first episodes of the training curves are flat: the random warm-up."""
    parts = []
    for name, runs in curves.items():
        if not runs:
            continue
        steps = None
        policy = Path(config.policies.get(name) or shipped_policy_path(name)).with_suffix(".json")
        if policy.exists():
            steps = (json.loads(policy.read_text()).get("sac") or {}).get("initial_random_steps")
        end = figures.warmup_episode(runs)
        if end is not None:
            parts.append(f"{LABELS[name]}: the first {steps if steps is not None else 'initial_random_steps'} "
                         f"environment steps, about {end:.0f} episodes (the random flights crash early, so "
                         "episodes are short)")
    if not parts:
        return ""
    return ("The first episodes are flat because the actions are uniformly random warm-up steps "
            "(the SAC preset's `initial_random_steps`) and no gradient step is taken until they are collected; "
            "the test policy is the untrained network meanwhile. " + "; ".join(parts) + ".")


def _gains_rows(config: ReproduceConfig) -> list[dict]:
    """The PID gains the experiments fly beside the paper's, one row per gain."""
    from quadrl.controllers.gains import gains_path

    files = {}
    if "pose-pid" in config.controllers:
        files["pose PID (flown)"] = gains_path(config.pose_gains or DEFAULT_POSE_GAINS)
        files["pose PID (paper)"] = gains_path("paper-pose")
    if "cascade" in config.controllers:
        files["velocity PID (shipped tuned)"] = gains_path(DEFAULT_VELOCITY_GAINS)
        files["velocity PID (paper)"] = gains_path("paper-velocity")
    if not files:
        return []
    loaded = {label: json.loads(path.read_text()) for label, path in files.items()}
    names = list(next(iter(loaded.values()))["gains"])
    extra = sorted({k for d in loaded.values() for k in (d.get("trajectory") or {})})
    rows = []
    for name in names + extra:
        row = {"gain": name}
        for label, data in loaded.items():
            value = {**data["gains"], **(data.get("trajectory") or {})}.get(name)
            row[label] = "-" if value is None else f"{value:.4g}"
        rows.append(row)
    return rows


def _training_run_rows(config: ReproduceConfig, curves: dict) -> list[dict]:
    """Each training run's last test point and, for the shipped policies, its selection rate (the
    adaptive controller's one shipped run: chosen by evaluation, README "Adaptive controller")."""
    rows = []
    for name, runs in curves.items():
        selection = {}
        policy = Path(config.policies.get(name) or shipped_policy_path(name)).with_suffix(".json")
        if name not in config.policies and policy.exists():
            selection = json.loads(policy.read_text()).get("selection") or {}
            if name == "adaptive" and len(runs) == 1:
                selection = {"selected": 0}
        rates = selection.get("selection_success_rate") or []
        for k, run in enumerate(runs):
            if not run:
                continue
            last = run[-1]
            number = int(last.get("run", k) or k)

            def num(key, digits):
                try:
                    value = float(last[key])
                except (KeyError, TypeError, ValueError):
                    return "-"
                return "-" if not math.isfinite(value) else f"{value:.{digits}f}"

            rows.append({
                "controller": LABELS[name], "run": str(number), "episodes": last.get("episode", "-"),
                "transitions": last.get("env_steps", "-"),
                "test success": num("test_success", 2), "test return": num("test_return", 1),
                "test final error (m)": num("test_error", 3),
                "selection success rate": f"{rates[number]:.0%}" if number < len(rates) and rates[number] is not None else "-",
                "selected": "yes" if selection.get("selected") == number else "",
            })
    return rows


def build_report(config: ReproduceConfig, results: Results, made: dict, meta: dict,
                 curves: dict | None = None, adaptive_runs: list | None = None) -> document.Report:
    def figs(*keys):
        return [made[k] for k in keys if k in made]

    command = meta["command"]
    preamble = [
        ("command", f"`{command}`"), ("wall time", f"{meta['wall_time_s'] / 60:.1f} min on {meta['machine']}"),
        ("commit", f"`{meta['commit']}`"), ("quadrl", meta["quadrl"]),
        ("protocol", f"until {config.successes} successes or {config.max_tests} tests per controller and experiment, seed {config.seed}; "
                     f"maps from {config.map_tests} further tests per controller"),
    ] + _provenance(config)
    sections = [
        document.Section("Waypoint experiment", "Ours beside the paper's (Table 8): success rate; settling time and final "
                         "errors as mean (standard deviation) over the successful flights. No disturbances, as in the paper."
                         "\n\n" + WAYPOINT_SUCCESS_TEXT,
                         tables.waypoint_rows(results), figs("maps-waypoint", "position", "attitude")),
        document.Section("Payload course", "Ours beside the paper's (Table 9): success rate with sensor noise and motor delay; "
                         "completion time as mean ± 95% confidence half-width over the successful flights.\n\n"
                         + PAYLOAD_PRECISE_TEXT,
                         tables.payload_rows(results), figs("maps-payload", "heatmap-xy", "heatmap-xz")),
        document.Section("Beyond the paper: waypoint experiment with disturbances",
                         "The waypoint experiment with the paper's sensor noise and motor delay (the paper mentions it "
                         "but does not tabulate it); the metrics as in the waypoint table.\n\n" + _settling_text(results),
                         tables.waypoint_rows(results, "waypoint-disturbed", with_paper=False)),
        document.Section("Beyond the paper: payload course without disturbances",
                         "The payload course with neither sensor noise nor motor delay (the fixed-vehicle comparison "
                         "needs it); the metrics as in the payload table.",
                         tables.payload_rows(results, "payload-undisturbed", with_paper=False)),
        document.Section("Failures", "Tests flown, successes and failures by reason (leaving the 4 m box, tilting past 90 degrees, "
                         "a leg's 12.5 s running out) in every experiment.", tables.failure_rows(results)),
        document.Section("Fixed vehicle vs. domain randomization", _fixed_text(results), None, figs("fixed")),
        document.Section("Training", "Test points of the training runs of each learned controller. "
                         + _warmup_text(config, curves or {}), None, figs("training", "training-adaptive")),
        document.Section("Training runs", "Each run's last test point; for the shipped policies the success rate "
                         "on the selection set, and which run was selected (the best) [paper 5]. The adaptive "
                         "controller's test point is its own training course's (paper's vehicles; budgeted in "
                         "transitions), its shipped run chosen by evaluation among others (README, \"Adaptive "
                         "controller\").",
                         _training_run_rows(config, {**(curves or {}), **({"adaptive": adaptive_runs} if adaptive_runs else {})})
                         or None),
        document.Section("PID gains", "The gains the experiments fly beside the paper's (its Tables of PID gains; "
                         "`T_e` and `r_t` shape the pose PID's reference trajectory). Ours were tuned with CMA-ES "
                         "on our simulator, the paper's on its own.", _gains_rows(config) or None, figs("tuning")),
        document.Section("Files", "Per-test rows: `experiments/CONTROLLER/EXPERIMENT/tests.csv`; summaries beside them; "
                         "tables: `tables/*.csv`; figures: `figures/*.png`; what ran: `reproduce.json`."),
    ]
    return document.Report("quadrl: the paper's experiments, reproduced", preamble, sections)


def discard_damaged_jobs(out: str | Path) -> list[Path]:
    """Before a resume: every finished job under ``out/experiments`` whose files are damaged or
    disagree with its summary loses its ``summary.json`` (the mark of a finished job), so it is
    flown again rather than drawn from; one line on stderr says so. Returns those folders."""
    discarded = []
    for marker in sorted(Path(out).glob("experiments/*/*/summary.json")):
        why = damaged_job(marker.parent)
        if why is not None:
            print(f"reproduce --resume: {marker.parent.relative_to(out)}: {why}; running that experiment again", file=sys.stderr, flush=True)
            marker.unlink()
            discarded.append(marker.parent)
    return discarded


def reproduce(config: ReproduceConfig = ReproduceConfig(), out: str | Path = "results", *, progress: bool = True,
              command: str = "quadrl reproduce", curves: dict[str, list[list[dict]]] | None = None,
              resume: bool = False) -> dict:
    """Run the experiments and write the tables, figures and report; returns ``reproduce.json``'s
    content. ``curves``: the training runs' metrics per learned controller (default: the
    shipped ones). ``resume``: reuse the experiments an earlier run finished (same protocol,
    same policy and gains files)."""
    out = Path(out)
    started = time.perf_counter()
    if resume:
        discard_damaged_jobs(out)
    results = run_experiments(config, out, progress=progress, resume=resume)
    table_rows = {
        "waypoint": tables.waypoint_rows(results), "payload": tables.payload_rows(results),
        "waypoint-disturbed": tables.waypoint_rows(results, "waypoint-disturbed", with_paper=False),
        "payload-undisturbed": tables.payload_rows(results, "payload-undisturbed", with_paper=False),
        "failures": tables.failure_rows(results),
    }
    for name, rows in table_rows.items():
        write_csv(out / "tables" / f"{name}.csv", rows)
    if curves is None:
        # The paper's three share a preset and an episode axis; the adaptive controller's curve (by transitions, on its
        # own course) ships beside its policy (adaptive.metrics.csv).
        curves = {n: read_training_runs(shipped_training_files(n)) for n in PAPER_LEARNED if n in config.controllers and n not in config.policies}
    adaptive_runs = (read_training_runs(shipped_training_files("adaptive"))
                     if "adaptive" in config.controllers and "adaptive" not in config.policies else None)
    warm_start = None
    if adaptive_runs is not None:
        from quadrl.controllers.learned import shipped_policy_path
        from quadrl.policy.file import load_policy

        warm_start = load_policy(shipped_policy_path("adaptive"), "adaptive")[1].get("warm_start")
    made = make_figures(results, curves, out / "figures", tuning_logs(config), adaptive_runs, warm_start)
    robust = None
    if config.stress_tests:
        from quadrl.report import robustness

        robust = robustness.run_robustness(config, out, progress=progress, resume=resume, stress_tests=config.stress_tests)
        table_rows.update(robust["tables"])
        robustness.write_summary(out, robust)
    meta = {
        "command": command, "config": asdict(config), "commit": git_commit(), "quadrl": __version__,
        "machine": f"{platform.machine()}, {_cpu_count()} cores", "wall_time_s": time.perf_counter() - started,
        "figures": [name for name, _ in made.values()], "tables": table_rows,
        "summaries": {f"{c}/{e}": r.summary for (c, e), r in results.experiments.items()},
    }
    report = build_report(config, results, made, meta, curves, adaptive_runs)
    if robust is not None:
        from quadrl.report import robustness

        at = next(i for i, sec in enumerate(report.sections) if sec.title == "Training")
        report.sections[at:at] = robustness.sections(robust)
        meta["figures"].append("stress.png")
    atomic_write_text(out / "report.md", document.markdown(report))
    atomic_write_text(out / "report.html", document.html_page(report, out / "figures"))
    meta["wall_time_s"] = time.perf_counter() - started
    write_json(out / "reproduce.json", meta)
    return meta


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass(frozen=True)
class RetrainConfig:
    """``quadrl reproduce --retrain``: the paper's whole pipeline before the experiments."""

    preset: str = "fast"
    runs: int = 10
    """Training runs per learned controller; the best is selected [paper 5]."""
    tune_iterations: int = 1000
    """CMA-ES iterations per PID [paper 4.1.1]."""
    episodes: int | None = None
    """Override the preset's episode count (for quick looks; the preset's by default)."""
    backend: str = "local"
    seed: int = 0
    selection_tests: int = 100
    """Payload-course tests per run on the selection set, and on the report set [chosen]."""

    def __post_init__(self):
        from quadrl.rl.runs import BACKENDS
        from quadrl.rl.sac import PRESETS

        if self.preset not in PRESETS:
            raise ValueError(f"preset = {self.preset!r} is unknown; choose one of {sorted(PRESETS)}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend = {self.backend!r} must be one of {BACKENDS}")
        for name in ("runs", "tune_iterations", "selection_tests"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be an integer >= 1")
        if self.episodes is not None and (not isinstance(self.episodes, int) or self.episodes < 1):
            raise ValueError(f"episodes = {self.episodes!r} must be an integer >= 1 or None")


def retrain(retrain_config: RetrainConfig, out: str | Path, *, progress: bool = True) -> tuple[dict, str, dict]:
    """Tune both PIDs, then train and select every learned controller (the cascade over the
    freshly tuned velocity PID). Each step resumes from its checkpoints, so an interrupted
    ``--retrain`` picks up where it stopped. Returns the selected policies, the pose gains file
    and the training curves."""
    from quadrl.pipeline.selection import select_best
    from quadrl.rl.runs import run_all
    from quadrl.rl.sac import preset
    from quadrl.rl.train import TrainConfig
    from quadrl.tune.cmaes import TuneConfig, checkpoint_path, tune

    out = Path(out)
    c = retrain_config
    gains = {}
    for controller in ("pose-pid", "velocity-pid"):
        path = out / "gains" / f"{controller}.json"
        # A finished tuning keeps its checkpoint; resuming it runs no further iterations.
        tune(TuneConfig(controller=controller, iterations=c.tune_iterations, seed=c.seed + 1), path,
             resume=checkpoint_path(path).exists(), progress=progress)
        gains[controller] = str(path)
    overrides = {"episodes": c.episodes} if c.episodes else {}
    policies, curves = {}, {}
    for controller in PAPER_LEARNED:
        folder = out / "train" / controller
        config = TrainConfig(controller=controller, sac=preset(c.preset, **overrides), seed=c.seed,
                             velocity_gains=gains["velocity-pid"] if controller == "cascade" else None)
        if progress:
            print(f"training {controller}: {c.runs} run(s), preset {c.preset} ({c.backend})", flush=True)
        files = run_all(config, c.runs, folder, backend=c.backend, resume=True)
        selection = select_best(controller, files, tests=c.selection_tests, out=folder)
        policies[controller] = selection["selected_policy"]
        curves[controller] = read_training_runs(sorted(folder.glob("run-*/metrics.csv")))
    return policies, gains["pose-pid"], curves


def reproduce_with_retraining(config: ReproduceConfig, retrain_config: RetrainConfig, out: str | Path = "results", *,
                              progress: bool = True, command: str = "quadrl reproduce --retrain", resume: bool = False) -> dict:
    policies, pose_gains, curves = retrain(retrain_config, Path(out) / "retrain", progress=progress)
    config = replace(config, policies={**config.policies, **policies}, pose_gains=pose_gains)
    meta = reproduce(config, out, progress=progress, command=command, curves=curves, resume=resume)
    meta["retrain"] = asdict(retrain_config)
    write_json(Path(out) / "reproduce.json", meta)
    return meta
