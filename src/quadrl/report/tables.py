"""The waypoint and payload tables: our figures beside the paper's and the difference, as rows
that become CSV, Markdown and HTML alike."""

from __future__ import annotations

import html
import math

from quadrl.report import paper
from quadrl.report.experiments import LABELS, Results

COLUMNS = ("controller", "metric", "ours", "paper", "difference")

_WAYPOINT_METRICS = (
    ("settling_time", "settling time (s)", 2),
    ("horizontal_error", "horizontal error (m)", 3),
    ("vertical_error", "vertical error (m)", 3),
)


def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _row(controller: str, metric: str, ours: float | None, ours_text: str, theirs: float | None, theirs_text: str,
         unit_of_difference: str, digits: int, spread: float | None = None, paper_spread: float | None = None) -> dict:
    scale = 100.0 if unit_of_difference == "pp" else 1.0
    difference = (ours - theirs) * scale if _finite(ours) and _finite(theirs) else math.nan
    difference_text = "-" if not _finite(difference) else f"{difference:+.{digits}f}" + (" pp" if unit_of_difference == "pp" else "")
    return {
        "controller": LABELS[controller], "metric": metric, "ours": ours_text, "paper": theirs_text, "difference": difference_text,
        "ours_value": ours, "ours_spread": spread, "paper_value": theirs, "paper_spread": paper_spread, "difference_value": difference,
    }


def _success_row(controller: str, summary: dict, theirs: float | None) -> dict:
    ours = summary["success_rate"]
    return _row(controller, "success rate", ours, f"{ours:.1%} ({summary['successes']} of {summary['tests']})",
                theirs, "-" if theirs is None else f"{theirs:.1%}", "pp", 1)


def _precise_row(controller: str, summary: dict, what: str) -> dict:
    """The stricter success beside the paper's [chosen, issue 15]; the paper has no such figure."""
    ours = summary.get("precise_success_rate", math.nan)
    text = "-" if not _finite(ours) else f"{ours:.1%} ({summary['precise_successes']} of {summary['tests']})"
    return _row(controller, f"precise success rate ({what})", ours, text, None, "-", "pp", 1)


PRECISE_WAYPOINT = "within 0.1 m over the last second and settled"
PRECISE_PAYLOAD = "back at P within 0.1 m"


def _mean_std_text(mean, std, digits: int) -> str:
    return "-" if not _finite(mean) else f"{mean:.{digits}f} ({std:.{digits}f})"


def _summaries(results: Results, experiment: str, published: dict):
    """``(controller, our summary, the paper's figures or None)`` for each controller flown."""
    for (controller, name), result in results.experiments.items():
        if name == experiment:
            yield controller, result.summary, published.get(controller)


def waypoint_rows(results: Results, experiment: str = "waypoint", with_paper: bool = True) -> list[dict]:
    """Success rate, settling time and final errors (mean and standard deviation over the
    successful runs) per controller."""
    rows = []
    for controller, summary, published in _summaries(results, experiment, paper.WAYPOINT if with_paper else {}):
        rows.append(_success_row(controller, summary, published and published["success_rate"]))
        rows.append(_precise_row(controller, summary, PRECISE_WAYPOINT))
        for key, label, digits in _WAYPOINT_METRICS:
            mean, std = summary[f"{key}_mean"], summary[f"{key}_std"]
            theirs = published[key] if published else (None, None)
            rows.append(_row(controller, label, mean, _mean_std_text(mean, std, digits), theirs[0],
                             "-" if theirs[0] is None else _mean_std_text(*theirs, digits), "", digits, std, theirs[1]))
    return rows


def payload_rows(results: Results, experiment: str = "payload", with_paper: bool = True) -> list[dict]:
    """Success rate and completion time (mean with its 95% confidence half-width) per controller."""
    rows = []
    for controller, summary, published in _summaries(results, experiment, paper.PAYLOAD if with_paper else {}):
        rows.append(_success_row(controller, summary, published and published["success_rate"]))
        rows.append(_precise_row(controller, summary, PRECISE_PAYLOAD))
        mean, ci = summary["completion_time_mean"], summary["completion_time_ci95"]
        ours_text = "-" if not _finite(mean) else f"{mean:.3f} ± {ci:.3f}" if _finite(ci) else f"{mean:.3f}"
        theirs = published["completion_time"] if published else (None, None)
        rows.append(_row(controller, "completion time (s)", mean, ours_text, theirs[0],
                         "-" if theirs[0] is None else f"{theirs[0]:.3f} ± {theirs[1]:.3f}", "", 3, ci, theirs[1]))
    return rows


def failure_rows(results: Results) -> list[dict]:
    """Tests, successes and the failures by reason, per controller and experiment."""
    rows = []
    for (controller, experiment), result in results.experiments.items():
        summary = result.summary
        rows.append({"controller": LABELS[controller], "experiment": experiment, "tests": summary["tests"],
                     "successes": summary["successes"], "precise successes": summary.get("precise_successes", "-"), **{k.replace("_", " "): v for k, v in summary["failures"].items()}})
    return rows


def markdown(rows: list[dict], columns: tuple[str, ...] | None = None) -> str:
    columns = columns or (COLUMNS if rows and "metric" in rows[0] else tuple(rows[0]) if rows else COLUMNS)
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    previous = None
    for row in rows:
        cells = [row[c] for c in columns]
        if cells[0] == previous:
            cells[0] = ""
        else:
            previous = cells[0]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def html_table(rows: list[dict], columns: tuple[str, ...] | None = None) -> str:
    columns = columns or (COLUMNS if rows and "metric" in rows[0] else tuple(rows[0]) if rows else COLUMNS)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = []
    for row in rows:
        body.append("<tr>" + "".join(f"<td>{html.escape(str(row[c]))}</td>" for c in columns) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
