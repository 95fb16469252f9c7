"""The README states what the code does: its effects and stress-axes tables are the code's own,
its results tables are the files ``quadrl reproduce`` and ``quadrl stress`` wrote (kept in
``docs/results``), and the paper's two tables are what this commit flies at seed 0."""

import csv
from pathlib import Path

import pytest

from quadrl.report.readme import (GENERATED, README_FIGURES, axes_markdown, effects_markdown, readme_blocks,
                                  results_markdown, update_readme)

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
KEPT = ROOT / "docs" / "results"
"""The results files behind the README's blocks, as ``python -m quadrl.report.readme update`` keeps them."""


def test_effects_table_is_the_codes():
    assert effects_markdown() in README


def test_stress_axes_table_is_the_codes():
    assert axes_markdown() in README


def test_every_results_block_of_the_readme_is_its_results_file():
    blocks = readme_blocks(README)
    assert set(blocks) == set(GENERATED)
    for name, body in blocks.items():
        assert body == results_markdown(name, KEPT), f"README block {name!r} differs from docs/results/{GENERATED[name]}: " \
                                                     "run `python -m quadrl.report.readme update`"
    for name in README_FIGURES:
        assert (ROOT / "docs" / "figures" / name).is_file(), name


def test_every_kept_figure_is_one_the_readme_shows():
    # A figure in docs/figures that the README does not show goes stale unseen (the report draws
    # every figure in results/figures).
    for path in (ROOT / "docs" / "figures").iterdir():
        assert f"docs/figures/{path.name}" in README, f"docs/figures/{path.name} is not in the README: remove it"


def test_update_keeps_the_sources_rewrites_a_stale_block_and_names_it(tmp_path):
    stale = README.replace("| fully learned | success rate |", "| fully learned | success rate (stale) |", 1)
    path = tmp_path / "README.md"
    path.write_text(stale)
    kept = tmp_path / "kept"
    assert update_readme(path, KEPT, figures=None, kept=kept) == ["waypoint"]
    assert path.read_text() == README
    assert (kept / GENERATED["stress"]).read_bytes() == (KEPT / GENERATED["stress"]).read_bytes()
    # the stress run's config travels with its csv, for `separation --peers-from`
    assert (kept / "stress" / "stress.json").read_bytes() == (KEPT / "stress" / "stress.json").read_bytes()
    assert update_readme(path, KEPT, figures=None, kept=kept) == []
    with pytest.raises(ValueError, match="does not exist; run `quadrl reproduce"):
        update_readme(path, tmp_path / "nowhere", figures=None, kept=kept)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: r[k] for k in ("controller", "metric", "ours", "paper", "difference")} for r in csv.DictReader(f)]


def test_the_results_tables_are_what_this_commit_flies_at_seed_0():
    """The waypoint and payload experiments of ``quadrl reproduce`` (seed 0, 100 successes, the
    shipped controllers), flown again: the same table, figure for figure."""
    from quadrl.eval.protocol import evaluate
    from quadrl.report.experiments import CONTROLLERS, EXPERIMENTS, ReproduceConfig, Results, _experiment_config
    from quadrl.report.tables import payload_rows, waypoint_rows

    config = ReproduceConfig()
    results = Results()
    for experiment in (e for e in EXPERIMENTS if e.name in GENERATED):
        evaluation = _experiment_config(config, experiment)
        for name in CONTROLLERS:
            results.experiments[(name, experiment.name)] = evaluate(config.load(name), evaluation, progress=False)
    keys = ("controller", "metric", "ours", "paper", "difference")
    for name, rows in (("waypoint", waypoint_rows(results)), ("payload", payload_rows(results))):
        assert [{k: r[k] for k in keys} for r in rows] == _rows(KEPT / GENERATED[name]), \
            f"docs/results/{GENERATED[name]} is not what this commit flies: run `quadrl reproduce` and `python -m quadrl.report.readme update`"
