"""Checks of the ``quadrl`` command's options, run after parsing and before any work starts: a bad
value gets one line naming the option, the value and what is allowed, and an output that cannot
be written is found before the compute, not after it. Imports nothing heavy (``quadrl --help``).

A check is ``check(option, value) -> value`` that raises :class:`OptionError`.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Callable

from quadrl.names import CONTROL_HZ

SEED_MAX = 2**32 - 1
"""Largest seed: pycma and NumPy's legacy generator take 32-bit seeds [chosen: one range for
every command]."""

FPS_MIN = 0.01
"""Fewest frames per second of flight time [chosen]: a GIF holds one frame for at most 655 s."""

Check = Callable[[str, object], object]


class OptionError(ValueError):
    """A command-line option with a value that is not allowed."""


SHOW_MAX = 160
"""Longest value an error message repeats whole [chosen: a deep temporary path fits (a test's
under pytest-xdist is about 100 characters; at 80 it was cut and the user lost its end); a
pasted blob does not]."""


def _show(value) -> str:
    text = repr(str(value)) if isinstance(value, Path) else repr(value)
    return text if len(text) <= SHOW_MAX else text[: SHOW_MAX - 3] + "..."


def integer(minimum: int, maximum: int | None = None, why: str = "") -> Check:
    """An integer in ``[minimum, maximum]``."""
    allowed = f"an integer >= {minimum}" if maximum is None else f"an integer in [{minimum}, {maximum}]"

    def check(option: str, value):
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum or (maximum is not None and value > maximum):
            raise OptionError(f"{option} = {_show(value)} must be {allowed}{why}")
        return value

    return check


def number(minimum: float, maximum: float) -> Check:
    """A finite number in ``[minimum, maximum]``."""

    def check(option: str, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and minimum <= value <= maximum):
            raise OptionError(f"{option} = {_show(value)} must be a number in [{minimum:g}, {maximum:g}]")
        return value

    return check


COUNT = integer(1)
"""How many of something (tests, iterations, runs, episodes ...): at least one."""

SEED = integer(0, SEED_MAX)


def workers(option: str, value):
    """Processes: 0 (one per core) up to the number of cores."""
    cores = os.cpu_count() or 1
    return integer(0, cores, f" (0: one per core; more processes than the {cores} cores only slow it down)")(option, value)


def fps(option: str, value):
    """Frames per second of flight time: finite, in [FPS_MIN, CONTROL_HZ]."""
    allowed = f"allowed: {FPS_MIN:g} to {CONTROL_HZ} frames per second of flight time"
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise OptionError(f"{option} = {_show(value)} must be a finite number; {allowed}")
    if value <= 0:
        raise OptionError(f"{option} = {value!r} must be > 0; {allowed}")
    if value > CONTROL_HZ:
        raise OptionError(f"{option} = {value!r} must be in (0, {CONTROL_HZ}] (one frame per control step at most); {allowed}")
    if value < FPS_MIN:
        raise OptionError(f"{option} = {value!r} is too slow for a GIF (a frame lasts at most 655 s); {allowed}")
    return value


def _reason(err: Exception) -> str:
    """Why the file system refused, without the (possibly very long) path."""
    return getattr(err, "strerror", None) or type(err).__name__


def _path_text(option: str, value) -> Path:
    """A non-empty path a file system can hold and a message can print."""
    text = str(value)
    if not text.strip():
        raise OptionError(f"{option} = {_show(value)} is empty; give a path")
    if "\0" in text:
        raise OptionError(f"{option} = {_show(value)} holds a NUL character, which no path can hold")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise OptionError(f"{option} = {_show(value)} is not valid UTF-8; give a path in UTF-8") from None
    return Path(text)


def _probe(option: str, folder: Path) -> None:
    """Create ``folder`` (and its parents) and a file in it, then remove the file."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle, probe = tempfile.mkstemp(dir=folder, prefix=".quadrl-write-test-")
        os.close(handle)
        os.unlink(probe)
    except OSError as err:
        raise OptionError(f"{option}: cannot create or write the folder {_show(folder)}: {_reason(err)}") from None


def output_dir(option: str, value) -> Path:
    """A folder that exists (created here) and can be written."""
    path = _path_text(option, value)
    try:
        is_other = path.exists() and not path.is_dir()
    except (OSError, ValueError) as err:
        raise OptionError(f"{option} = {_show(value)} is not a usable path: {_reason(err)}") from None
    if is_other:
        raise OptionError(f"{option} = {_show(value)} is an existing file; give a folder (created if missing)")
    _probe(option, path)
    return path


def output_file(option: str, value) -> Path:
    """A file that can be written (its folder is created here); an existing file is replaced."""
    path = _path_text(option, value)
    text = str(value)
    if text.endswith(("/", os.sep)) or path.name in ("", ".", ".."):
        raise OptionError(f"{option} = {_show(value)} names a folder; give a file name")
    try:
        exists, is_dir, is_file = path.exists(), path.is_dir(), path.is_file()
    except (OSError, ValueError) as err:
        raise OptionError(f"{option} = {_show(value)} is not a usable path: {_reason(err)}") from None
    if is_dir:
        raise OptionError(f"{option} = {_show(value)} is an existing folder; give a file name")
    if exists and not is_file:
        raise OptionError(f"{option} = {_show(value)} exists and is not a regular file; give a file name")
    if exists and not os.access(path, os.W_OK):
        raise OptionError(f"{option} = {_show(value)} is read-only")
    _probe(option, path.parent)
    return path


def control_hz(option: str, value):
    """A control rate in Hz: finite, within [1, 1000] (``quadrl.envs.core.CONTROL_HZ_RANGE``)."""
    import math

    if not isinstance(value, (int, float)) or not math.isfinite(value) or not 1.0 <= value <= 1000.0:
        raise OptionError(f"{option} {_show(value)} is outside the allowed range: it must be a rate in [1, 1000] Hz")
    return float(value)
