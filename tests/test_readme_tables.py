"""The README states what the code does: its effects and stress-axes tables are the code's own."""

from pathlib import Path

from quadrl.report.readme import axes_markdown, effects_markdown

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def test_effects_table_is_the_codes():
    assert effects_markdown() in README


def test_stress_axes_table_is_the_codes():
    assert axes_markdown() in README
