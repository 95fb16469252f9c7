"""Where a controller parts from the paper's controllers on the robustness suite (issue 13's
stress criterion), read from a ``stress.csv`` of ``quadrl stress``.

Two checks, per controller that is not one of the peers:

* **cells**: at the ``hardest`` last levels of every axis (the ladders run from the paper's
  condition to the hardest level), is its success rate at least ``margin`` above the best of
  the peers (the paper's fully-learned policy, cascade and pose PID)?
* **below the reference**: on which levels is its success rate below the lower end of the
  reference's (the fully-learned policy's) Wilson interval, i.e. worse than it "by more than its
  interval"?

Both need the peers flown on the same ladders, tests and seed: ``quadrl stress`` computes them
when the peers are among the controllers and records them in ``stress.json``; a controller flown
later is compared by running the suite again with ``--resume`` in the folder that holds the
peers' finished jobs (only the new controller flies), or, where it was flown alone into a folder
of its own (``quadrl stress --controllers adaptive --policy P --out NEW``), with ``--peers-from``
the ``stress.csv`` of a run that flew the peers: both runs' ``stress.json`` must agree on the seed,
tests, vehicles, control rate, base disturbances and the shared axes' ladders.

    .venv/bin/python -m quadrl.eval.separation STRESS_CSV [--controller adaptive] [--peers-from PEERS_STRESS_CSV]
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

PEERS = ("fully-learned", "cascade", "pose-pid")
"""The paper's controllers [issue 13: "the best of the paper's controllers (fully learned, cascade, pose PID)"]."""
REFERENCE = "fully-learned"
"""The controller no other should fall below by more than its interval [issue 13]."""
MARGIN = 0.10
"""Points above the best peer a cell needs [issue 13: "at least 10 points"]."""
HARDEST = 2
"""Levels per axis the cells are taken from, the last of each ladder [issue 13: "the two hardest levels"]."""


def _rate(row: dict) -> float:
    return float(row["success_rate"])


def separation(rows: list[dict], controller: str, *, peers: tuple[str, ...] = PEERS, reference: str = REFERENCE,
               margin: float = MARGIN, hardest: int = HARDEST) -> dict | None:
    """The criterion for ``controller`` over stress rows (``stress.csv``'s, in ladder order), or
    None where it or one of ``peers`` or ``reference`` was not flown on every axis it was."""
    by_cell: dict[tuple[str, str, float], dict] = {}
    axes: dict[str, list[float]] = {}
    for row in rows:
        axis, level = str(row["axis"]), float(row["level"])
        by_cell[(str(row["controller"]), axis, level)] = row
        if str(row["controller"]) == controller:
            axes.setdefault(axis, []).append(level)
    if not axes:
        return None
    needed = set(peers) | {reference}
    if any((c, a, lv) not in by_cell for c in needed for a, levels in axes.items() for lv in levels):
        return None
    cells, below = [], []
    for axis, levels in axes.items():
        for level in levels[-hardest:]:
            rate = _rate(by_cell[(controller, axis, level)])
            rates = {p: _rate(by_cell[(p, axis, level)]) for p in peers}
            known = {p: r for p, r in rates.items() if not math.isnan(r)}
            best = max(known, key=known.get) if known else None
            best_rate = known[best] if best else float("nan")
            # 0.57 - 0.47 is 0.09999999999999998 in binary floating point: round before comparing.
            met = not math.isnan(rate) and best is not None and round(rate - best_rate, 9) >= margin
            # A rate is a share of the feasible tests: where the best peer is within the margin
            # of all of them, no controller can meet the cell.
            attainable = best is not None and round(best_rate + margin, 9) <= 1.0
            cells.append({"axis": axis, "level": level, "success_rate": rate, "best_peer": best,
                          "best_peer_rate": best_rate, "met": met, "attainable": attainable})
        for level in levels:
            rate, ref = _rate(by_cell[(controller, axis, level)]), by_cell[(reference, axis, level)]
            low = float(ref["ci_low"])
            # Wilson's lower end of 0 successes is 0 up to rounding (1e-17): compare with a tolerance.
            if not math.isnan(rate) and not math.isnan(low) and rate < low - 1e-9:
                below.append({"axis": axis, "level": level, "success_rate": rate,
                              "reference_rate": _rate(ref), "reference_ci_low": low})
    return {"controller": controller, "peers": list(peers), "reference": reference, "margin": margin,
            "hardest": hardest, "met": sum(c["met"] for c in cells), "cells_total": len(cells),
            "cells_attainable": sum(c["attainable"] for c in cells), "cells": cells, "below_reference": below}


def separations(rows: list[dict], **options) -> dict[str, dict]:
    """:func:`separation` of every flown controller that is not a peer, where it can be computed."""
    peers = options.get("peers", PEERS)
    names = dict.fromkeys(str(r["controller"]) for r in rows)
    out = {}
    for name in names:
        if name not in peers:
            result = separation(rows, name, **options)
            if result is not None:
                out[name] = result
    return out


def _listed(items: list[str], most: int = 12) -> str:
    return "; ".join(items[:most]) + (f"; and {len(items) - most} more" if len(items) > most else "")


def summary_lines(result: dict) -> list[str]:
    """Two lines for a person: the cells met, and the levels below the reference."""
    met = [f"{c['axis']} {c['level']:g} ({c['success_rate']:.0%} vs {c['best_peer_rate']:.0%})" for c in result["cells"] if c["met"]]
    below = [f"{b['axis']} {b['level']:g} ({b['success_rate']:.0%} vs {b['reference_rate']:.0%}, interval from "
             f"{b['reference_ci_low']:.0%})" for b in result["below_reference"]]
    out_of_reach = [f"{c['axis']} {c['level']:g} (" + ("no feasible test" if c["best_peer"] is None else f"best {c['best_peer_rate']:.0%}") + ")"
                    for c in result["cells"] if not c["attainable"]]
    name, n = result["controller"], result["hardest"]
    reach = (f"; out of any controller's reach (the best within {result['margin'] * 100:g} points of 100%, or no feasible test): "
             + _listed(out_of_reach) if out_of_reach else "")
    return [f"{name}: {result['met']} of {result['cells_total']} cells (the {n} hardest levels of each axis) at least "
            f"{result['margin'] * 100:g} points above the best of {', '.join(result['peers'])}" + (": " + _listed(met) if met else "") + reach,
            f"{name}: below {result['reference']} by more than its interval at " + (_listed(below) if below else "no level")]


def _by_axis(entries: list[dict]) -> str:
    """``axis a, b; axis c`` from entries with ``axis`` and ``level``."""
    axes: dict[str, list[str]] = {}
    for e in entries:
        axes.setdefault(e["axis"], []).append(f"{e['level']:g}")
    return "; ".join(f"{a} {', '.join(levels)}" for a, levels in axes.items())


def separation_rows(rows: list[dict], labels: dict[str, str] | None = None) -> list[dict]:
    """One table row per controller :func:`separations` covers (the README's and the report's)."""
    labels = labels or {}
    out = []
    for name, r in separations(rows).items():
        met = [c for c in r["cells"] if c["met"]]
        out.append({"controller": labels.get(name, name),
                    f"hardest {r['hardest']} levels, >= {r['margin'] * 100:g} points above the paper's best": f"{r['met']} of {r['cells_total']}"
                    + (f": {_by_axis(met)}" if met else ""),
                    f"below {labels.get(r['reference'], r['reference'])} by more than its interval": _by_axis(r["below_reference"]) or "nowhere"})
    return out


def read_rows(path: str | Path) -> list[dict]:
    """The rows of a ``stress.csv``; ``ValueError`` (one line) for a missing or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist; run `quadrl stress --out {path.parent}` first")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    columns = {"controller", "axis", "level", "success_rate", "ci_low", "ci_high"}
    if not rows or not columns <= set(rows[0]):
        raise ValueError(f"{path} is not a stress.csv of `quadrl stress` (it needs the columns {', '.join(sorted(columns))})")
    return rows


PROTOCOL_FIELDS = ("seed", "tests", "vehicles", "control_hz")
"""``stress.json`` config fields two runs must share for their rows to be compared (with the base
disturbances and the shared axes' ladders)."""


def _protocol(csv_path: Path) -> tuple[dict, dict]:
    """A run's protocol (its config fields and base disturbances) and its ladders, from the
    ``stress.json`` beside its ``stress.csv``."""
    import json

    meta_path = csv_path.parent / "stress.json"
    if not meta_path.is_file():
        raise ValueError(f"{meta_path} does not exist: --peers-from needs both runs' stress.json to check they were flown alike")
    meta = json.loads(meta_path.read_text())
    protocol = {k: meta.get("config", {}).get(k) for k in PROTOCOL_FIELDS}
    protocol["base_disturbances"] = meta.get("base_disturbances")
    return protocol, {axis: [float(x) for x in levels] for axis, levels in meta.get("ladders", {}).items()}


def with_peers_from(rows: list[dict], path: Path, peers_path: Path, peers: tuple[str, ...] = PEERS,
                    reference: str = REFERENCE) -> list[dict]:
    """``rows`` (of the ``stress.csv`` at ``path``) with the peers' and the reference's rows taken
    from the ``stress.csv`` at ``peers_path`` instead; ``ValueError`` (one line) where the two runs'
    ``stress.json`` differ in their protocol or in a shared axis's ladder."""
    (mine, my_ladders), (theirs, their_ladders) = _protocol(path), _protocol(peers_path)
    for name in mine:
        if mine[name] != theirs[name]:
            raise ValueError(f"--peers-from {peers_path}: {name} = {theirs[name]!r} there but {mine[name]!r} in {path}; "
                             "fly the peers with the same protocol")
    for axis in sorted(set(my_ladders) & set(their_ladders)):
        if my_ladders[axis] != their_ladders[axis]:
            shown = [", ".join(f"{x:g}" for x in ladder[axis]) for ladder in (their_ladders, my_ladders)]
            raise ValueError(f"--peers-from {peers_path}: the {axis} ladder is {shown[0]} there but {shown[1]} in {path}")
    named = set(peers) | {reference}
    return [r for r in rows if r["controller"] not in named] + [r for r in read_rows(peers_path) if r["controller"] in named]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m quadrl.eval.separation", description=__doc__.split("\n\n")[0])
    parser.add_argument("stress_csv", help="a stress.csv of `quadrl stress`")
    parser.add_argument("--controller", help="the controller to check (default: every flown one that is not a peer)")
    parser.add_argument("--peers-from", metavar="PEERS_STRESS_CSV",
                        help=f"take {', '.join(PEERS)} from this stress.csv (a run of the same seed, tests and ladders)")
    args = parser.parse_args(argv)
    try:
        rows = read_rows(args.stress_csv)
        if args.peers_from is not None:
            rows = with_peers_from(rows, Path(args.stress_csv), Path(args.peers_from))
        if args.controller is not None:
            result = separation(rows, args.controller)
            if result is None:
                flown = ", ".join(dict.fromkeys(r["controller"] for r in rows))
                raise ValueError(f"--controller {args.controller!r}: needs it and {', '.join(PEERS)} in {args.stress_csv} "
                                 f"(flown there: {flown})")
            results = {args.controller: result}
        else:
            results = separations(rows)
            if not results:
                raise ValueError(f"{args.stress_csv} holds no controller beside {', '.join(PEERS)} with all of them flown")
    except ValueError as err:
        parser.exit(2, f"error: {err}\n")
    for result in results.values():
        print("\n".join(summary_lines(result)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
