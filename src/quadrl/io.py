"""Files that must never be left half-written: every write goes to a temporary file in the same
folder and is moved into place atomically (``os.replace``); checkpoints carry a SHA-256 that is
verified before they are parsed. And worker pools whose processes never outlive their owner."""

from __future__ import annotations

import csv
import ctypes
import hashlib
import io
import json
import math
import multiprocessing
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Iterable

import numpy as np


_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return _atomic_write(path, (data,))


def _atomic_write(path: str | os.PathLike, chunks) -> Path:
    """Write the byte chunks (bytes or memoryviews, not joined: a checkpoint is large) to a
    temporary file beside ``path``, then move it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            for chunk in chunks:
                f.write(chunk)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are for everyone who may read them
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


_CHECKED = "quadrl-checked"
"""First word of a checksummed file: ``quadrl-checked KIND v1 sha256=HEX bytes=N`` then a newline
and the ``N`` bytes of payload whose SHA-256 is ``HEX``."""


def atomic_write_checked(path: str | os.PathLike, kind: str, payload: bytes | memoryview) -> Path:
    """Write ``payload`` atomically behind a one-line header with its kind, length and SHA-256,
    which :func:`read_checked` verifies before anything parses the payload. ``kind``: one word
    (``training-checkpoint``)."""
    if not kind or any(c.isspace() for c in kind):
        raise ValueError(f"kind = {kind!r} must be one word")
    payload = memoryview(payload).cast("B")
    header = f"{_CHECKED} {kind} v1 sha256={hashlib.sha256(payload).hexdigest()} bytes={payload.nbytes}\n"
    return _atomic_write(path, (header.encode("ascii"), payload))


def read_checked(path: str | os.PathLike, kind: str, remedy: str) -> memoryview:
    """The payload of a file :func:`atomic_write_checked` wrote, verified; otherwise one-line
    ``ValueError``: the file, what is wrong with it, and ``remedy`` (what the user can do)."""
    path = Path(path)
    name = kind.replace("-", " ")

    def fail(what: str) -> ValueError:
        return ValueError(f"{path} {what}; {remedy}")

    if path.is_dir():
        raise fail(f"is a directory, not a {name}")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise fail("does not exist") from None
    except OSError as e:
        raise fail(f"cannot be read ({e.strerror or e})") from None
    if not data:
        raise fail(f"is empty (0 bytes): not a {name}")
    end = data.find(b"\n", 0, 256)
    words = data[:end].decode("ascii", "replace").split(" ") if end > 0 else []
    if len(words) != 5 or words[0] != _CHECKED or not words[3].startswith("sha256=") or not words[4].startswith("bytes="):
        raise fail(f"is not a {name} of this quadrl (random bytes, damaged, or written by an older version)")
    if words[1] != kind:
        raise fail(f"is a {words[1].replace('-', ' ')}, not a {name}")
    if words[2] != "v1":
        raise fail(f"is a {name} of format {words[2]}; this quadrl reads v1")
    payload = memoryview(data)[end + 1 :]
    expected = words[4][len("bytes="):]
    if not expected.isdigit():
        raise fail(f"has a damaged header (bytes={expected!r})")
    if payload.nbytes != int(expected):
        raise fail(f"is truncated or damaged: {payload.nbytes} bytes of payload where its header says {expected}")
    if hashlib.sha256(payload).hexdigest() != words[3][len("sha256="):]:
        raise fail("is damaged: its content does not match the SHA-256 stored with it")
    return payload


class ViewReader(io.RawIOBase):
    """A seekable binary file over a memoryview, without copying it (``io.BytesIO`` would: a
    checkpoint's payload is the size of the replay buffer)."""

    def __init__(self, view: memoryview):
        self.view = memoryview(view).cast("B")
        self.pos = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = max(0, min(len(buffer), self.view.nbytes - self.pos))
        buffer[:n] = self.view[self.pos : self.pos + n]
        self.pos += n
        return n

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self.pos, io.SEEK_END: self.view.nbytes}[whence]
        self.pos = max(0, base + offset)
        return self.pos

    def tell(self) -> int:
        return self.pos


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN; null reads as "not defined"
    return value


def write_json(path: str | os.PathLike, data: Any) -> Path:
    return atomic_write_text(path, json.dumps(_jsonable(data), indent=2, sort_keys=False) + "\n")


def write_csv(path: str | os.PathLike, rows: Iterable[dict]) -> Path:
    """``rows`` as CSV, written atomically. The columns are every key of any row, in the order
    they first appear, and a row without one leaves it empty: a run resumed by a newer quadrl
    logs columns its older rows lack."""
    rows = list(rows)
    buf = io.StringIO()
    if rows:
        columns = list(dict.fromkeys(key for row in rows for key in row))
        writer = csv.DictWriter(buf, fieldnames=columns, restval="", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def write_npz(path: str | os.PathLike, **arrays) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def git_commit(checkout: Path | None = None) -> str:
    """The commit of the quadrl checkout this code runs from (or of ``checkout``): provenance of
    every result file, with ``-dirty`` after it where tracked files differ from that commit (the
    result then came from code no commit holds); ``unknown`` outside a git checkout."""
    here = checkout or Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=here).stdout.strip()
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                 text=True, check=True, cwd=here).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{head}-dirty" if changed else head


# ------------------------------------------------------------------------- worker processes
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
WATCHDOG_PERIOD_S = 0.5
"""How often a pool worker checks that its owner still lives (the fallback where the kernel
cannot be asked to kill it) [chosen]."""


def process_pool(workers: int, initializer=None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """A process pool whose workers end with the process that made it, however it ends
    (``kill -9`` included): on Linux the kernel sends them SIGKILL when their parent dies
    (``prctl(PR_SET_PDEATHSIG)``); everywhere a watchdog thread in each worker exits it once its
    parent is gone. ``initializer(*initargs)`` then runs in each worker."""
    context = multiprocessing.get_context()
    direct = context.get_start_method() in ("fork", "spawn")  # forkserver: the server is the parent
    return ProcessPoolExecutor(workers, mp_context=context, initializer=_init_pool_worker,
                               initargs=(os.getpid(), direct, initializer, initargs))


def _init_pool_worker(owner: int, direct: bool, initializer, initargs: tuple) -> None:
    die_with_parent(owner, direct)
    if initializer is not None:
        initializer(*initargs)


def die_with_parent(owner: int, direct: bool = True) -> None:
    """Pool worker initializer: make this process end when ``owner`` (the pool's maker) ends.
    ``direct``: ``owner`` is this process's parent (fork and spawn; with forkserver the server
    is, and it exits when its owner does)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watchdog below still covers it
    parent = os.getppid()
    # The owner may have died between fork and prctl (then no signal will ever come): this
    # process has been handed to another parent already.
    if (direct and parent != owner) or not _alive(owner):
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent, owner), name="quadrl-parent-watchdog", daemon=True).start()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _watch_parent(parent: int, owner: int) -> None:
    while True:
        time.sleep(WATCHDOG_PERIOD_S)
        if os.getppid() != parent or not _alive(owner):
            os._exit(1)


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, as hex (the provenance of exports and warm starts)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
