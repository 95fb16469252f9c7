"""Worker processes end with their parent, whatever kills it: ``kill -9`` of ``quadrl tune`` (its
CMA-ES fitness pool) and of a multi-run training (the local backend's pool) leaves no process
behind; a worker whose parent died before it could ask the kernel to kill it exits at once."""

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quadrl.io import die_with_parent

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")


def _children(pid: int) -> set[int]:
    """Every process whose parent is ``pid`` (from /proc)."""
    found = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        if int(fields[1]) == pid and fields[0] != "Z":
            found.add(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return state[state.rindex(")") + 2] != "Z"


def _kill_parent_then_wait(command: list[str], workers: int, tmp_path) -> tuple[set[int], list[int]]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        pool: set[int] = set()
        while time.time() < deadline and proc.poll() is None:
            pool = {p for p in _children(proc.pid) if Path(f"/proc/{p}/cmdline").read_bytes() == Path(f"/proc/{proc.pid}/cmdline").read_bytes()}
            if len(pool) >= workers:
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert len(pool) >= workers, f"found {len(pool)} pool workers, expected {workers}"
        everything = _children(proc.pid)  # the pool workers and any helper (resource tracker)
        time.sleep(1.0)  # let the workers get busy
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 5.0
        while time.time() < deadline and any(_alive(p) for p in everything):
            time.sleep(0.05)
        return everything, [p for p in everything if _alive(p)]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_kill_9_of_tune_takes_its_workers_along(tmp_path):
    command = [sys.executable, "-m", "quadrl.cli", "tune", "pose-pid", "--iterations", "1000", "--vehicles", "4",
               "--popsize", "6", "--workers", "2", "--out", str(tmp_path / "pose.json"), "--quiet"]
    workers, survivors = _kill_parent_then_wait(command, 2, tmp_path)
    for pid in survivors:
        os.kill(pid, signal.SIGKILL)
    assert not survivors, f"{len(survivors)} of {len(workers)} processes outlived a kill -9 of quadrl tune"


def test_kill_9_of_a_multi_run_training_takes_its_workers_along(tmp_path):
    code = (
        "from quadrl.rl.sac import SACConfig; from quadrl.rl.train import TrainConfig; from quadrl.rl.runs import run_all;"
        "c = SACConfig(preset='test', episodes=100000, num_envs=2, hidden=(16, 16), buffer_size=10_000, initial_random_steps=100,"
        " batch_size=32, gradient_steps_per_episode=2);"
        f"run_all(TrainConfig('fully-learned', c, test_every=100000, checkpoint_every=100000), 2, r'{tmp_path / 'runs'}', workers=2)"
    )
    workers, survivors = _kill_parent_then_wait([sys.executable, "-c", code], 2, tmp_path)
    for pid in survivors:
        os.kill(pid, signal.SIGKILL)
    assert not survivors, f"{len(survivors)} of {len(workers)} processes outlived a kill -9 of a multi-run training"


def _worker_of_a_dead_owner(owner: int) -> None:
    die_with_parent(owner, direct=True)
    time.sleep(30)  # only reached if die_with_parent let it live


def test_a_worker_whose_owner_is_already_gone_exits_at_once():
    """The race prctl cannot close: the owner died between fork and the initializer. The
    worker sees another parent than the owner it was made for and exits."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # reaped: its pid names no process now
    worker = multiprocessing.get_context("fork").Process(target=_worker_of_a_dead_owner, args=(dead.pid,))
    start = time.time()
    worker.start()
    worker.join(10)
    assert worker.exitcode == 1 and time.time() - start < 5
    live = multiprocessing.get_context("fork").Process(target=die_with_parent, args=(os.getpid(),))
    live.start()
    live.join(10)
    assert live.exitcode == 0  # a worker whose owner lives goes on (here: returns from the initializer)


WATCHDOG_ONLY = """
import multiprocessing, os, sys, time
from quadrl.io import die_with_parent

def worker(owner):
    sys.platform = "elsewhere"  # no prctl: only the watchdog thread can notice the owner's death
    die_with_parent(owner)
    time.sleep(60)

if __name__ == "__main__":
    p = multiprocessing.get_context("fork").Process(target=worker, args=(os.getpid(),))
    p.start()
    print(p.pid, flush=True)
    time.sleep(60)
"""


def test_the_watchdog_alone_ends_a_worker_whose_parent_was_killed(tmp_path):
    script = tmp_path / "owner.py"
    script.write_text(WATCHDOG_ONLY)
    owner = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(owner.stdout.readline())
        time.sleep(0.5)
        assert _alive(worker)
        owner.send_signal(signal.SIGKILL)
        owner.wait()
        deadline = time.time() + 5.0
        while time.time() < deadline and _alive(worker):
            time.sleep(0.05)
        gone = not _alive(worker)
        if not gone:
            os.kill(worker, signal.SIGKILL)
        assert gone, "the watchdog did not end the worker within 5 s of its parent's death"
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()
