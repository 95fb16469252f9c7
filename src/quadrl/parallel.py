"""How many cores the batched simulator may use, set once per process.

The integrator can split a large batch over numba threads (vehicles are independent, so the
split changes no number). It uses one thread unless ``QUADRL_SIM_THREADS`` asks for more (see
:func:`sim_threads` for why); processes that run side by side (the stress and reproduce
workers, multi-run training) set it to one each in any case, so that together they never ask for
more cores than the machine has.
"""

from __future__ import annotations

import os

PARALLEL_MIN_BATCH = 512
"""Below this many vehicles a step is too short for threads to pay [chosen: measured with
benchmarks/sim_throughput.py on two cores, where two threads lose at 256 vehicles (0.86x) and
win at 1024 (1.75x)]."""

THREADING_LAYER = "workqueue"
"""numba's threading layer [chosen]: the one that survives ``fork``. GNU OpenMP, numba's default
here, aborts any process forked after a parallel kernel ran ("fork() called from a process
already using GNU OpenMP"), and the tuning, training and stress pools fork. Its limit, no
parallel kernels from two Python threads at once, does not meet quadrl's one-thread use.
``NUMBA_THREADING_LAYER`` set by the user wins."""

_threads: int | None = None


def available_cores() -> int:
    """Cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def sim_threads() -> int:
    """Threads the integrator may use in this process."""
    global _threads
    if _threads is None:
        env = os.environ.get("QUADRL_SIM_THREADS")
        if env is not None:
            try:
                value = int(env)
            except ValueError:
                raise ValueError(f"QUADRL_SIM_THREADS = {env!r} must be a whole number >= 1") from None
            if value < 1:
                raise ValueError(f"QUADRL_SIM_THREADS = {env!r} must be a whole number >= 1")
            _threads = value
        else:
            # One by default: on this 2-core machine splitting the batch made the raw simulator
            # 1.5x faster at 1024 vehicles but the vector environment 25-30% slower (534-580
            # against 729-835 steps/s, benchmarks/env_throughput.py, idle machine): the threads'
            # hand-offs cost more than they save between the Python work of each step.
            _threads = 1
    return _threads


def set_sim_threads(n: int) -> None:
    """Limit the integrator to ``n`` threads in this process (workers call it with 1)."""
    global _threads
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"simulator threads = {n!r} must be a whole number >= 1")
    _threads = n


def parallel_chunks(n_vehicles: int) -> int:
    """Chunks to split a batch of ``n_vehicles`` into: 1 (serial) for small batches."""
    if n_vehicles < PARALLEL_MIN_BATCH:
        return 1
    threads = sim_threads()
    if threads <= 1:
        return 1
    import numba  # already imported by the integrator; here for its thread count

    if "NUMBA_THREADING_LAYER" not in os.environ and numba.config.THREADING_LAYER == "default":
        numba.config.THREADING_LAYER = THREADING_LAYER
    usable = min(threads, numba.config.NUMBA_NUM_THREADS)
    numba.set_num_threads(usable)
    return usable
