"""The README's tables that the code itself states or that ``quadrl reproduce`` wrote, as
Markdown, so the README says what the code does (tests compare them) and a new effect or axis
shows up in it by construction.

The results tables sit in the README between markers, ``<!-- generated: NAME ... -->`` and
``<!-- end generated: NAME -->``; ``update`` copies their source files from a results folder
(``quadrl reproduce``'s ``--out``, which git ignores) into ``docs/results`` (committed), rewrites
every block from those copies, and copies the figures the README shows into ``docs/figures``:

    .venv/bin/python -m quadrl.report.readme update [--results results] [--readme README.md]
    .venv/bin/python -m quadrl.report.readme effects|axes|stress|separation STRESS_CSV
"""

from __future__ import annotations

import argparse
import csv
import re
import shutil
from pathlib import Path

GENERATED = {
    "waypoint": "tables/waypoint.csv",
    "payload": "tables/payload.csv",
    "stress": "stress/stress.csv",
    "separation": "stress/stress.csv",
}
"""README block name -> the results file (relative to the results folder) it is made of: the
tables of ``quadrl reproduce --out results``, and ``quadrl stress --out results/stress``."""
README_FIGURES = ("success-maps-payload.png", "payload-heatmap-xy.png", "training-curves.png")
"""Figures of ``results/figures`` the README shows from ``docs/figures``."""
_BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+)[^>]*-->\n)(?P<body>.*?)(\n<!-- end generated: (?P=name) -->)", re.S)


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


def separation_markdown(path: str | Path) -> str:
    """A ``stress.csv``'s controllers beside the paper's three: the issue's stress criterion
    (:mod:`quadrl.eval.separation`)."""
    from quadrl.eval.separation import read_rows, separation_rows
    from quadrl.report.stress_figure import LABELS

    rows = separation_rows(read_rows(path), LABELS)
    if not rows:
        raise ValueError(f"{path} holds no controller beside the paper's fully-learned, cascade and pose-pid with all three flown")
    return _markdown(rows)


def results_markdown(name: str, results: str | Path = "results") -> str:
    """The README block ``name`` (of :data:`GENERATED`) as the results folder's file gives it."""
    from quadrl.report.tables import markdown

    if name not in GENERATED:
        raise ValueError(f"README block {name!r} is not generated; generated blocks: {sorted(GENERATED)}")
    path = Path(results) / GENERATED[name]
    if not path.is_file():
        command = f"quadrl stress --out {path.parent}" if name in ("stress", "separation") else f"quadrl reproduce --out {results}"
        raise ValueError(f"{path} does not exist; run `{command}` first")
    if name == "stress":
        return stress_markdown(path)
    if name == "separation":
        return separation_markdown(path)
    with open(path, newline="") as f:
        return markdown(list(csv.DictReader(f)))


def readme_blocks(text: str) -> dict[str, str]:
    """The generated blocks of a README text: name -> body."""
    return {m["name"]: m["body"] for m in _BLOCK.finditer(text)}


DOCS_RESULTS = "docs/results"
"""Where the results files behind the README's blocks are kept in the repository."""


def update_readme(readme: str | Path = "README.md", results: str | Path = "results",
                  figures: str | Path | None = "docs/figures", kept: str | Path | None = DOCS_RESULTS) -> list[str]:
    """Copy the source of every generated block of ``readme`` from ``results`` into ``kept``,
    rewrite the blocks from there (``kept=None``: straight from ``results``), and copy
    :data:`README_FIGURES` into ``figures``; returns the names of the blocks that changed.
    ``ValueError`` for a block of unknown name or a missing results file."""
    readme = Path(readme)
    text = readme.read_text()
    changed: list[str] = []
    source = results
    if kept is not None:
        for name in readme_blocks(text):
            if name not in GENERATED:
                raise ValueError(f"README block {name!r} is not generated; generated blocks: {sorted(GENERATED)}")
            origin = Path(results) / GENERATED[name]
            if not origin.is_file():
                results_markdown(name, results)  # the one-line error naming the command to run
            target = Path(kept) / GENERATED[name]
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(origin, target)
            meta = origin.parent / "stress.json"
            if origin.name == "stress.csv" and meta.is_file():
                # kept beside its stress.csv, so that `python -m quadrl.eval.separation NEW.csv
                # --peers-from docs/results/stress/stress.csv` can check the runs were flown alike
                shutil.copyfile(meta, target.parent / meta.name)
        source = kept

    def rewrite(m: re.Match) -> str:
        body = results_markdown(m["name"], source)
        if body != m["body"]:
            changed.append(m["name"])
        return m.group(1) + body + m.group(4)

    new = _BLOCK.sub(rewrite, text)
    if new != text:
        from quadrl.io import atomic_write_bytes

        atomic_write_bytes(readme, new.encode())
    if figures is not None:
        for name in README_FIGURES:
            source = Path(results) / "figures" / name
            if source.is_file():
                shutil.copyfile(source, Path(figures) / name)
    return changed


def main() -> None:
    parser = argparse.ArgumentParser(description="print a README table from the code or a result file, "
                                                 "or update the README's generated blocks from a results folder")
    parser.add_argument("table", choices=("effects", "axes", "stress", "separation", "update"))
    parser.add_argument("path", nargs="?", help="stress, separation: the stress.csv to tabulate")
    parser.add_argument("--results", default="results", help="update: quadrl reproduce's output folder (default %(default)s)")
    parser.add_argument("--readme", default="README.md", help="update: the README to rewrite (default %(default)s)")
    parser.add_argument("--kept", default=DOCS_RESULTS, help="update: where the blocks' source files are kept (default %(default)s)")
    args = parser.parse_args()
    if args.table == "update":
        try:
            changed = update_readme(args.readme, args.results, kept=args.kept)
        except ValueError as e:
            parser.exit(2, f"error: {e}\n")
        print(f"{args.readme}: " + (f"rewrote {', '.join(changed)}" if changed else "already in step") + f" with {args.results} (kept in {args.kept})")
    elif args.table in ("stress", "separation"):
        if not args.path:
            parser.error(f"{args.table} needs the path of a stress.csv")
        try:
            print(stress_markdown(args.path) if args.table == "stress" else separation_markdown(args.path))
        except ValueError as e:
            parser.exit(2, f"error: {e}\n")
    else:
        print(effects_markdown() if args.table == "effects" else axes_markdown())


if __name__ == "__main__":
    main()
