"""The README's tables that the code itself states, as Markdown, so the README says what the
code does (a test compares them) and a new effect or axis shows up in it by construction.

    .venv/bin/python -m quadrl.report.readme effects|axes|stress STRESS_CSV
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def _markdown(rows: list[dict]) -> str:
    columns = list(rows[0])
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(str(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def effects_markdown() -> str:
    """Every disturbance effect: where it acts, its unit, off and paper values, how to write it."""
    from quadrl.envs.effects import effect_table

    return _markdown(effect_table())


def axes_markdown() -> str:
    """Every stress axis and its default ladder."""
    from quadrl.eval.stress import AXES

    return _markdown([{"axis": f"`{a.name}`", "what": a.description, "unit": a.unit,
                       "ladder": ", ".join(f"{v:g}" for v in a.levels)} for a in AXES.values()])


def stress_markdown(path: str | Path) -> str:
    """A ``stress.csv`` as one row per controller and axis: success rate (%) at every level."""
    from quadrl.report.stress_figure import LABELS

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for name in dict.fromkeys(r["controller"] for r in rows):
        for axis in dict.fromkeys(r["axis"] for r in rows):
            sel = [r for r in rows if r["controller"] == name and r["axis"] == axis]
            cells = []
            for r in sel:
                rate = float(r["success_rate"])
                cells.append(f"{float(r['level']):g}: " + ("-" if rate != rate else f"{rate:.0%}")
                             + (f" ({r['infeasible']} inf.)" if int(r["infeasible"]) else ""))
            out.append({"controller": LABELS.get(name, name), "axis": axis, "success rate by level": ", ".join(cells)})
    return _markdown(out)


def main() -> None:
    parser = argparse.ArgumentParser(description="print a README table from the code or a result file")
    parser.add_argument("table", choices=("effects", "axes", "stress"))
    parser.add_argument("path", nargs="?", help="stress: the stress.csv to tabulate")
    args = parser.parse_args()
    if args.table == "stress":
        if not args.path:
            parser.error("stress needs the path of a stress.csv")
        print(stress_markdown(args.path))
    else:
        print(effects_markdown() if args.table == "effects" else axes_markdown())


if __name__ == "__main__":
    main()
