"""Every example of the README runs as written.

- Python blocks run in README order in one namespace, as a reader would paste them into one session.
- ``console`` blocks: each ``$ quadrl ...`` line runs and prints exactly the lines below it.
- ``bash`` blocks: each line that starts with ``quadrl`` and is an example (no ``[...]`` or ``a|b``
  synopsis) runs in a scratch folder (where ``src`` is the repository's, so an example may name a
  shipped file as it would from the repository root) and exits 0; the long ones (a 1000-iteration tuning, the
  main job, a training) are checked as far as they go without running: parsed and every
  option check passed (:func:`quadrl.cli.check_arguments`), with the reason they do not run.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
FENCE = re.compile(r"^```(?P<lang>\w*)\n(?P<body>.*?)^```", re.M | re.S)
BLOCKS = [(m["lang"], m["body"]) for m in FENCE.finditer(README)]

LONG = {
    "tune": "1000 CMA-ES iterations take 8-22 min",
    "reproduce": "the main job takes minutes (it is the README's first command)",
    "train": "a training takes minutes to hours",
}
"""Subcommands whose README examples are checked without running, and why."""


def _command_lines(lang: str) -> list[str]:
    lines = []
    for body in (b for lg, b in BLOCKS if lg == lang):
        for line in body.splitlines():
            command = line.split("  #")[0].split(" # ")[0].strip()
            if command.startswith("quadrl ") and not re.search(r"\[|\w\|\w", command):
                lines.append(command)
    return lines


EXAMPLES = _command_lines("bash")


def _quadrl(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "quadrl.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_the_readme_has_examples_of_every_kind():
    assert sum(lang == "python" for lang, _ in BLOCKS) >= 2
    assert any(lang == "console" for lang, _ in BLOCKS)
    assert len(EXAMPLES) >= 5


def test_python_examples_run_in_order(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for lang, body in BLOCKS:
        if lang == "python":
            exec(compile(body, "README.md", "exec"), namespace)  # noqa: S102 - the README's own text


@pytest.mark.parametrize("command", EXAMPLES, ids=lambda c: c[:60])
def test_bash_examples_run(command, tmp_path):
    args = shlex.split(command)[1:]
    if args[0] in LONG:
        from quadrl.cli import build_parser, check_arguments

        parsed = build_parser().parse_args(args)
        parsed.argv = args
        check_arguments(parsed)  # every option check a run would make first
        return
    (tmp_path / "src").symlink_to(ROOT / "src")
    result = _quadrl(args, tmp_path)
    assert result.returncode == 0, f"{command}\n{result.stderr[-2000:]}"


def test_console_examples_print_what_the_readme_shows(tmp_path):
    checked = 0
    for body in (b for lang, b in BLOCKS if lang == "console"):
        lines = body.splitlines()
        for k, line in enumerate(lines):
            if not line.startswith("$ quadrl "):
                continue
            expected = []
            for follow in lines[k + 1:]:
                if follow.startswith("$ "):
                    break
                expected.append(follow)
            result = _quadrl(shlex.split(line[2:])[1:], tmp_path)
            assert (result.stdout + result.stderr).splitlines() == expected, line
            checked += 1
    assert checked >= 3
