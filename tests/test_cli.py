"""The ``quadrl`` command's first contact: instant help that imports nothing heavy, help text on
every option, the light names agreeing with the real registries, and every bad option value or
output path refused with one line (option, value, what is allowed) before any work starts."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from quadrl import cli, names
from quadrl import cli_checks as checks
from quadrl.cli import main

COMMANDS = ("evaluate", "tune", "train", "reproduce", "render")
"""The subcommands whose every option is checked here."""

HEAVY = ("torch", "numba", "matplotlib", "scipy", "cma", "quadrl.sim", "quadrl.envs", "quadrl.controllers",
         "quadrl.rl", "quadrl.tune", "quadrl.eval", "quadrl.report")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def run(argv: list[str], capsys) -> tuple[int, str]:
    """Exit code and stderr of ``quadrl ARGV``, whether it returns or exits."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


def assert_one_line_error(code: int, err: str, command: str | None = None) -> str:
    """Exit code 2 and, last on stderr, one ``quadrl CMD: error: ...`` line; no traceback."""
    assert code == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert re.match(rf"quadrl{' ' + command if command else '( [a-z-]+)?'}: error: ", last), err
    return last


# ------------------------------------------------------------------------------ help and names


def test_help_of_every_command_imports_nothing_heavy():
    code = f"""
import io, sys, contextlib
from quadrl import cli
commands = [[]] + [[c] for c in sorted({{a for a in cli.build_parser()._actions
                                        if a.__class__.__name__ == '_SubParsersAction'}}.pop().choices)]
for command in commands:
    with contextlib.redirect_stdout(io.StringIO()) as out:
        try:
            cli.main(command + ['--help'])
        except SystemExit as exit_:
            assert exit_.code == 0, (command, exit_.code)
    assert 'usage: quadrl' in out.getvalue(), command
    assert '%%' not in out.getvalue(), (command, 'a doubled percent sign: argparse formats help, not descriptions')
print(len(commands), [m for m in {HEAVY!r} if m in sys.modules])
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    count, loaded = result.stdout.split(" ", 1)
    assert int(count) >= 1 + len(COMMANDS)
    assert loaded.strip() == "[]", f"--help imported {loaded.strip()}"


def test_import_quadrl_reaches_the_controllers_and_registers_the_envs_lazily():
    code = """
import sys
import gymnasium
import quadrl
assert 'quadrl.envs' not in sys.modules and 'torch' not in sys.modules
env = gymnasium.make('quadrl/Waypoint-v0')
obs, _ = env.reset(seed=0)
controller = quadrl.controllers.load('fully-learned')
controller.reset(1, 0.025)
print(controller.name, controller.act(obs[None], None).shape)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "fully-learned (1, 4)"


def test_the_light_names_agree_with_the_registries():
    import gymnasium

    from quadrl import controllers, envs
    from quadrl.controllers.gains import CONTROLLER_KINDS
    from quadrl.controllers.learned import LEARNED
    from quadrl.envs.effects import EFFECTS
    from quadrl.eval.protocol import TASKS
    from quadrl.eval.stress import AXES
    from quadrl.report.experiments import CONTROLLERS
    from quadrl.rl.runs import BACKENDS
    from quadrl.rl.sac import PRESETS
    from quadrl.rl.train import CONTROLLERS as TRAINED
    from quadrl.sim.vehicle import DISTRIBUTIONS
    from quadrl.tune.fitness import CONTROL_HZ

    assert names.CONTROLLERS == tuple(controllers.available())
    assert names.PID_CONTROLLERS == CONTROLLER_KINDS
    assert names.LEARNED_CONTROLLERS == LEARNED == TRAINED
    assert names.REPORT_CONTROLLERS == CONTROLLERS
    assert names.TASKS == TASKS
    assert names.SAC_PRESETS == tuple(sorted(PRESETS))
    assert names.BACKENDS == BACKENDS
    assert names.VEHICLE_SETS == tuple(sorted(DISTRIBUTIONS))
    assert names.CONTROL_HZ == CONTROL_HZ
    assert names.EFFECTS == tuple(EFFECTS) and names.STRESS_AXES == tuple(AXES)
    assert names.ENV_IDS == envs.ENV_IDS == tuple(names.ENV_ENTRY_POINTS)
    # `import quadrl` registers the environments as quadrl.envs.register_envs would have.
    light = {env_id: gymnasium.registry.pop(env_id) for env_id in names.ENV_IDS}
    try:
        envs.register_envs()
        assert {env_id: gymnasium.registry[env_id] for env_id in names.ENV_IDS} == light
    finally:
        gymnasium.registry.update(light)


def test_every_option_has_help_with_its_default_and_every_value_is_checked():
    subparsers = _subparsers(cli.build_parser())
    assert set(COMMANDS) <= set(subparsers)
    for command, parser in subparsers.items():
        declared = {dest for dest, _, _ in parser.get_default("checks") or ()}
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            label = f"{command} {'/'.join(action.option_strings) or action.dest}"
            assert action.help and action.help.strip(), f"{label} has no help text"
            takes_value = action.nargs != 0 and not isinstance(action, (argparse.BooleanOptionalAction, argparse._AppendAction))
            if takes_value and action.option_strings:  # flags and repeatable options default to "not given"
                assert "default" in action.help or action.required, f"{label}: help does not give the default"
            if command in COMMANDS and (action.type in (int, float) or action.dest == "out"):
                assert action.dest in declared, f"{label} has no check"


# --------------------------------------------------------------------- counts, seeds, fps, sizes

HOVER = ["--controller", "hover", "--task", "payload"]
BAD_VALUES = [
    (["evaluate", *HOVER, "--successes", "0"], "--successes = 0 must be an integer >= 1"),
    (["evaluate", *HOVER, "--max-tests", "-1"], "--max-tests = -1 must be an integer >= 1"),
    (["evaluate", *HOVER, "--batch-size", "0"], "--batch-size = 0 must be an integer in [1, 4096]"),
    (["evaluate", *HOVER, "--batch-size", "100000"], "--batch-size = 100000 must be an integer in [1, 4096]"),
    (["evaluate", *HOVER, "--seed", "-1"], "--seed = -1 must be an integer in [0, 4294967295]"),
    (["evaluate", *HOVER, "--seed", str(2**32)], "--seed = 4294967296 must be an integer in [0, 4294967295]"),
    (["tune", "pose-pid", "--iterations", "0"], "--iterations = 0 must be an integer >= 1"),
    (["tune", "pose-pid", "--seed", "0"], "--seed = 0 must be an integer in [1, 4294967295]"),
    (["tune", "pose-pid", "--vehicles", "0"], "--vehicles = 0 must be an integer in [1, 1000]"),
    (["tune", "pose-pid", "--popsize", "1"], "--popsize = 1 must be an integer in [2, 200]"),
    (["tune", "pose-pid", "--checkpoint-every", "0"], "--checkpoint-every = 0 must be an integer >= 1"),
    (["tune", "pose-pid", "--workers", "-1"], "--workers = -1 must be an integer in [0, "),
    (["tune", "pose-pid", "--workers", str((os.cpu_count() or 1) + 1)], "more processes than the"),
    (["train", "--controller", "fixed", "--episodes", "0"], "--episodes = 0 must be an integer >= 1"),
    (["train", "--controller", "fixed", "--episodes", "-3"], "--episodes = -3 must be an integer >= 1"),
    (["train", "--controller", "fixed", "--runs", "0"], "--runs = 0 must be an integer >= 1"),
    (["train", "--controller", "fixed", "--seed", "-1"], "--seed = -1 must be an integer in [0, 4294967295]"),
    (["train", "--controller", "cascade", "--velocity-gains", "abc"], "no file or shipped gains named 'abc'"),
    (["train", "--controller", "fixed", "--velocity-gains", "paper-velocity"], "is for the cascade only"),
    (["reproduce", "--successes", "0"], "--successes = 0 must be an integer >= 1"),
    (["reproduce", "--max-tests", "0"], "--max-tests = 0 must be an integer >= 1"),
    (["reproduce", "--map-tests", "-2"], "--map-tests = -2 must be an integer >= 1"),
    (["reproduce", "--seed", "-2"], "--seed = -2 must be an integer in [0, 4294967295]"),
    (["reproduce", "--successes", "5", "--max-tests", "3"], "--max-tests = 3 must be >= --successes = 5"),
    (["reproduce", "--runs", "-5", "--tune-iterations", "-1", "--episodes", "-3"], "--runs = -5 must be an integer >= 1"),
    (["reproduce", "--retrain", "--tune-iterations", "-1"], "--tune-iterations = -1 must be an integer >= 1"),
    (["reproduce", "--retrain", "--episodes", "-3"], "--episodes = -3 must be an integer >= 1"),
    (["reproduce", "--runs", "3"], "--runs: only with --retrain"),
    (["reproduce", "--preset", "paper", "--backend", "local"], "--preset, --backend: only with --retrain"),
    (["render", "--controller", "hover", "--fps", "1e-9"], "--fps = 1e-09 is too slow for a GIF"),
    (["render", "--controller", "hover", "--fps", "nan"], "--fps = nan must be a finite number"),
    (["render", "--controller", "hover", "--fps", "inf"], "--fps = inf must be a finite number"),
    (["render", "--controller", "hover", "--fps", "-1"], "--fps = -1.0 must be > 0"),
    (["render", "--controller", "hover", "--fps", "41"], "--fps = 41.0 must be in (0, 40]"),
    (["render", "--controller", "hover", "--size", "0"], "--size = 0 must be an integer in [64, 2048]"),
    (["render", "--controller", "hover", "--size", "100000"], "--size = 100000 must be an integer in [64, 2048]"),
    (["render", "--controller", "hover", "--seed", "-1"], "--seed = -1 must be an integer in [0, 4294967295]"),
]


@pytest.mark.parametrize("argv,fragment", BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_bad_values_get_one_line_before_any_work(argv, fragment, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    last = assert_one_line_error(*run(argv, capsys), command=argv[0])
    assert fragment in last
    assert not list(tmp_path.iterdir()), "a refused command wrote something"


def test_unparsable_values_get_argparses_one_line(capsys):
    last = assert_one_line_error(*run(["evaluate", *HOVER, "--batch-size", "x"], capsys), "evaluate")
    assert "argument --batch-size: invalid int value: 'x'" in last
    last = assert_one_line_error(*run(["train", "--controller", "fixed", "--episodes", "1.5"], capsys), "train")
    assert "argument --episodes: invalid int value: '1.5'" in last


# ---------------------------------------------------------------------------------- output paths

FOLDER_OUT = {"evaluate": HOVER, "train": ["--controller", "fixed"], "reproduce": []}
FILE_OUT = {"tune": ["pose-pid"], "render": ["--controller", "hover"]}


@pytest.mark.parametrize("command", [*FOLDER_OUT, *FILE_OUT])
def test_empty_out_is_refused(command, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = [command, *{**FOLDER_OUT, **FILE_OUT}[command], "--out", ""]
    assert "--out = '' is empty; give a path" in assert_one_line_error(*run(argv, capsys), command)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("command", FOLDER_OUT)
def test_a_file_where_a_folder_is_expected(command, tmp_path, capsys):
    existing = tmp_path / "a-file"
    existing.write_text("keep me")
    last = assert_one_line_error(*run([command, *FOLDER_OUT[command], "--out", str(existing)], capsys), command)
    assert f"--out = '{existing}' is an existing file; give a folder" in last
    assert existing.read_text() == "keep me"


@pytest.mark.parametrize("command", FILE_OUT)
def test_a_folder_where_a_file_is_expected(command, tmp_path, capsys):
    last = assert_one_line_error(*run([command, *FILE_OUT[command], "--out", str(tmp_path)], capsys), command)
    assert f"--out = '{tmp_path}' is an existing folder; give a file name" in last
    last = assert_one_line_error(*run([command, *FILE_OUT[command], "--out", f"{tmp_path}/new/"], capsys), command)
    assert "names a folder; give a file name" in last


@pytest.mark.parametrize("command", [*FOLDER_OUT, *FILE_OUT])
def test_an_unwritable_place_is_found_up_front(command, capsys):
    out = "/proc/quadrl-test/out" + (".json" if command in FILE_OUT else "")
    last = assert_one_line_error(*run([command, *{**FOLDER_OUT, **FILE_OUT}[command], "--out", out], capsys), command)
    assert "--out: cannot create or write the folder '/proc/quadrl-test" in last


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nobody may write, root included (``chattr +i``; ``chmod`` for other users)."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        yield folder
        folder.chmod(0o755)
        return
    if subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("root, and this file system cannot make a folder immutable")
    try:
        yield folder
    finally:
        subprocess.run(["chattr", "-i", str(folder)], check=True)


@pytest.mark.parametrize("command", [*FOLDER_OUT, *FILE_OUT])
def test_a_read_only_folder_is_found_up_front(command, read_only_dir, capsys):
    out = read_only_dir / ("out.json" if command in FILE_OUT else "out")
    last = assert_one_line_error(*run([command, *{**FOLDER_OUT, **FILE_OUT}[command], "--out", str(out)], capsys), command)
    assert "--out: cannot create or write the folder" in last
    assert not list(read_only_dir.iterdir())


def test_paths_no_file_system_can_hold(capsys):
    last = assert_one_line_error(*run(["render", "--controller", "hover", "--out", "a\0b.gif"], capsys), "render")
    assert "holds a NUL character" in last
    last = assert_one_line_error(*run(["evaluate", *HOVER, "--out", "bad-\udcff"], capsys), "evaluate")
    assert "is not valid UTF-8" in last
    last = assert_one_line_error(*run(["evaluate", *HOVER, "--out", "x" * 5000], capsys), "evaluate")
    assert "--out" in last and len(last) < 300


def test_the_probe_leaves_nothing_behind(tmp_path):
    assert checks.output_dir("--out", tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert checks.output_file("--out", tmp_path / "c" / "f.gif") == tmp_path / "c" / "f.gif"
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == ["a", "a/b", "c"]


def test_interrupt_and_file_system_errors_during_the_work_are_one_line(tmp_path, monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    def disk_full(args):
        raise OSError(28, "No space left on device", str(tmp_path / "tests.csv"))

    monkeypatch.setattr(cli, "cmd_tune", interrupted)
    code, err = run(["tune", "pose-pid", "--out", str(tmp_path / "g.json")], capsys)
    assert code == 130 and err.strip() == "quadrl tune: interrupted; run it again with --resume to continue"
    monkeypatch.setattr(cli, "cmd_evaluate", disk_full)
    last = assert_one_line_error(*run(["evaluate", *HOVER, "--out", str(tmp_path)], capsys), "evaluate")
    assert last.endswith("tests.csv': No space left on device")


# ------------------------------------------------------------------------------------ properties

_NUMBER_TEXT = hs.one_of(
    hs.integers(-3, 3), hs.integers(-(2**40), 2**40), hs.floats(allow_nan=True, allow_infinity=True),
    hs.sampled_from(["", "abc", "1e3", "0x10", "--", "-", "1_000", " 7", "٣"]), hs.text(max_size=6),
).map(str)
_SEGMENT = hs.text(hs.characters(blacklist_characters="/\0", blacklist_categories=("Cs",)), min_size=1, max_size=8).filter(
    lambda s: s not in (".", ".."))
_PATH_TEXT = hs.one_of(
    hs.sampled_from(["", ".", "a-file", "a-dir", "a-dir/", "a-file/x", "/proc/x", "/proc/x.json", "x\0y", "bad-\udcff"]),
    hs.lists(_SEGMENT, min_size=1, max_size=3).map("/".join),
)
_OPTIONS = {
    "evaluate": {"--controller": hs.sampled_from([*names.CONTROLLERS, "nope"]), "--task": hs.sampled_from([*names.TASKS, "x"]),
                 "--successes": _NUMBER_TEXT, "--max-tests": _NUMBER_TEXT, "--batch-size": _NUMBER_TEXT,
                 "--seed": _NUMBER_TEXT, "--vehicles": hs.sampled_from(names.VEHICLE_SETS), "--out": _PATH_TEXT},
    "tune": {"--iterations": _NUMBER_TEXT, "--seed": _NUMBER_TEXT, "--vehicles": _NUMBER_TEXT, "--popsize": _NUMBER_TEXT,
             "--checkpoint-every": _NUMBER_TEXT, "--workers": _NUMBER_TEXT, "--out": _PATH_TEXT},
    "train": {"--controller": hs.sampled_from([*names.LEARNED_CONTROLLERS, "pose-pid"]), "--preset": hs.sampled_from(names.SAC_PRESETS),
              "--episodes": _NUMBER_TEXT, "--runs": _NUMBER_TEXT, "--seed": _NUMBER_TEXT,
              "--velocity-gains": hs.sampled_from(["paper-velocity", "paper-pose", "abc", "a-file", "a-dir"]),
              "--backend": hs.sampled_from(names.BACKENDS), "--out": _PATH_TEXT},
    "reproduce": {"--successes": _NUMBER_TEXT, "--max-tests": _NUMBER_TEXT, "--map-tests": _NUMBER_TEXT, "--seed": _NUMBER_TEXT,
                  "--runs": _NUMBER_TEXT, "--episodes": _NUMBER_TEXT, "--tune-iterations": _NUMBER_TEXT,
                  "--retrain": hs.just(None), "--out": _PATH_TEXT},
    "render": {"--controller": hs.sampled_from(names.CONTROLLERS), "--task": hs.sampled_from(names.TASKS),
               "--seed": _NUMBER_TEXT, "--fps": _NUMBER_TEXT, "--size": _NUMBER_TEXT, "--out": _PATH_TEXT},
}
_REQUIRED = {"evaluate": ("--controller", "--task"), "train": ("--controller",), "render": ("--controller",)}


@hs.composite
def _argv(draw) -> list[str]:
    command = draw(hs.sampled_from(COMMANDS))
    options = _OPTIONS[command]
    chosen = draw(hs.lists(hs.sampled_from(sorted(options)), unique=True, max_size=4))
    chosen = list(dict.fromkeys([*_REQUIRED.get(command, ()), *chosen]))
    argv = [command] + (["pose-pid"] if command == "tune" else [])
    for option in chosen:
        value = draw(options[option])
        argv += [option] if value is None else [option, value]
    return argv


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=_argv())
def test_any_arguments_give_one_clear_line_or_reach_the_command_checked(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").touch()
    (tmp_path / "a-dir").mkdir(exist_ok=True)
    (tmp_path / "a-file.json").unlink(missing_ok=True)
    reached = []
    for command in COMMANDS:  # the work itself is other tests' business: stop at the door
        monkeypatch.setattr(cli, f"cmd_{command}", lambda args: reached.append(args) or 0)
    code, err = run(argv, capsys)
    if code != 0:
        assert_one_line_error(code, err, argv[0])
        assert not reached
        return
    (args,) = reached
    for dest, option, check in args.checks:  # every value the command sees is within its range
        value = getattr(args, dest)
        if value is None:
            continue
        if check is checks.output_dir:
            assert value.is_dir() and os.access(value, os.W_OK)
        elif check is checks.output_file:
            assert not value.is_dir() and value.parent.is_dir()
        else:
            assert check(option, value) == value
    assert args.command != "reproduce" or args.max_tests >= args.successes


@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=_PATH_TEXT, kind=hs.sampled_from(["dir", "file"]))
def test_any_output_path_is_usable_or_refused(path, kind, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").touch()
    (tmp_path / "a-dir").mkdir(exist_ok=True)
    check = checks.output_dir if kind == "dir" else checks.output_file
    try:
        out = check("--out", path)
    except checks.OptionError as err:
        assert str(err).startswith("--out") and "\n" not in str(err)
        return
    if kind == "dir":
        assert out.is_dir()
    else:
        assert out.parent.is_dir() and not out.is_dir()
        out.write_bytes(b"x")  # the promise: the file can be written
        out.unlink()


def test_the_command_gets_the_parsed_values_and_the_retrain_defaults(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(cli, "cmd_reproduce", lambda args: seen.append(args) or 0)
    assert main(["reproduce", "--successes", "3", "--max-tests", "4", "--map-tests", "5", "--seed", "7",
                 "--out", str(tmp_path / "r")]) == 0
    (args,) = seen
    assert (args.successes, args.max_tests, args.map_tests, args.seed) == (3, 4, 5, 7)
    assert {k: getattr(args, k) for k in cli.RETRAIN_DEFAULTS} == cli.RETRAIN_DEFAULTS
    assert args.out == tmp_path / "r" and args.out.is_dir()
