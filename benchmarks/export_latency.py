"""Per-step latency of a shipped learned policy at batch 1 (fully-learned by default; ``--controller
adaptive``: the adaptive one with its history window): PyTorch, onnxruntime and the exported C, all
on one thread, in one run (``--policy PATH``: another policy file of that controller).

Each call is timed alone and the median is reported; the observations are recorded from payload
course flights (ReLU sparsity, which the C skips, is then what it is in flight). PyTorch and
onnxruntime are timed from Python (that is how they are used); the C is timed inside a small C
driver (``clock_gettime`` around each ``quadrl_policy_act``), built twice: with the flags the tests
use (``-std=c99 -O2``, baseline x86-64: ``fmaf`` is a libm call there), with
``-DQUADRL_POLICY_NO_FMA`` (a multiply and an add, no longer PyTorch's rounding) and with
``-march=native`` (the compiler emits the CPU's FMA and vector instructions, as a
flight-controller build for its own FPU does; the same bits as the first, tests/test_export_c.py).

    .venv/bin/python benchmarks/export_latency.py [--controller adaptive] [--calls 20000] [--policy PATH] [--no-integral]

Each runtime is timed as it is deployed, with the position integral every learned controller flies
with by default (``--no-integral``: the network alone, the paper's controller): PyTorch runs
``PositionIntegral.shift`` and the network (what ``LearnedController`` does per step, without its
128-row blocks), onnxruntime the graph with its ``state`` fed back, the C ``quadrl_policy_act``,
which steps the integral in its state; one more C row is the ``-march=native`` build with
``-DQUADRL_POLICY_NO_INTEGRAL``, the network alone, for what the integral costs. For the adaptive
controller every runtime also carries its window (PyTorch through ``ActorInputs``, as
``LearnedController`` does, onnxruntime its ``window`` state, the C its state struct), and where its
policy file asks for the mirror average (:mod:`quadrl.policy.symmetry`, the shipped one does) every
runtime runs the network on the row and its mirror image (PyTorch both rows in one pass), and where
it asks for the motor allocation (:mod:`quadrl.policy.allocation`, the shipped one does) every runtime
re-scales the commands (one more C row: ``-march=native -DQUADRL_POLICY_NO_ALLOCATION``).

The last line is ``c_us_per_step: X``, the ``-march=native`` build (goal: X <= 10).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "policy.h"

/* policy_bench OBS_FILE COUNT CALLS: time CALLS calls of quadrl_policy_act, cycling through COUNT
 * float32 observations; print the nanoseconds of each call, one per line. */
int main(int argc, char **argv)
{
    FILE *f;
    float *obs, action[4];
    long count, calls, k;
    quadrl_policy_state s;
    struct timespec t0, t1;
    double sink = 0.0;
    if (argc != 4) return 2;
    count = atol(argv[2]);
    calls = atol(argv[3]);
    obs = malloc(sizeof(float) * 12 * (size_t)count);
    f = fopen(argv[1], "rb");
    if (!obs || !f || fread(obs, sizeof(float) * 12, (size_t)count, f) != (size_t)count) return 3;
    fclose(f);
    quadrl_policy_reset(&s);
    for (k = 0; k < 1000; ++k) quadrl_policy_act(&s, obs + 12 * (k % count), action);
    for (k = 0; k < calls; ++k) {
        clock_gettime(CLOCK_MONOTONIC, &t0);
        quadrl_policy_act(&s, obs + 12 * (k % count), action);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        sink += action[0];
        printf("%ld\n", (long)((t1.tv_sec - t0.tv_sec) * 1000000000L + (t1.tv_nsec - t0.tv_nsec)));
    }
    fprintf(stderr, "checksum %g\n", sink);
    free(obs);
    return 0;
}
"""


def _median_us(call, inputs, calls: int) -> float:
    for k in range(min(1000, calls)):
        call(inputs[k % len(inputs)])
    times = []
    for k in range(calls):
        x = inputs[k % len(inputs)]
        t = time.perf_counter_ns()
        call(x)
        times.append(time.perf_counter_ns() - t)
    return statistics.median(times) / 1e3


def _c_median_us(folder: Path, flags: list[str], obs: np.ndarray, calls: int) -> float:
    exe = folder / "policy_bench"
    cc = shutil.which("cc")
    if cc is None:
        raise SystemExit("export_latency: no C compiler `cc` on PATH")
    subprocess.run([cc, *flags, "-I", str(folder), str(folder / "policy.c"), str(folder / "driver.c"), "-o", str(exe), "-lm"],
                   check=True)
    done = subprocess.run([str(exe), str(folder / "obs.f32"), str(len(obs)), str(calls)], check=True, capture_output=True, text=True)
    return statistics.median(int(v) for v in done.stdout.split()) / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="timed calls per runtime (default 20000)")
    parser.add_argument("--controller", default="fully-learned", choices=("fully-learned", "fixed", "adaptive"),
                        help="the learned motor controller to time (default fully-learned)")
    parser.add_argument("--policy", default=None, help="a policy file of that controller (default: the shipped one)")
    parser.add_argument("--no-integral", action="store_true", help="time the network alone, without the position integral")
    args = parser.parse_args()
    integral = not args.no_integral
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    import torch

    from quadrl.controllers.learned import LearnedController
    from quadrl.deploy import export
    from quadrl.deploy.c_export import CFLAGS
    from quadrl.deploy.onnx_export import ALLOCATION_INPUT, session
    from quadrl.deploy.parity import record_flights
    from quadrl.policy.allocation import MotorAllocation
    from quadrl.policy.inputs import ActorInputs
    from quadrl.policy.symmetry import averaged_actions

    torch.set_num_threads(1)
    name = args.controller
    reference = LearnedController(name, args.policy, integral=integral)
    obs = record_flights(reference, tests=16).obs.reshape(-1, 12)[:4000]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        onnx_path = export(name, "onnx", folder / "policy.onnx", args.policy, integral=integral)[0]
        export(name, "c", folder / "policy.c", args.policy, integral=integral)
        (folder / "driver.c").write_text(DRIVER)
        np.ascontiguousarray(obs, np.float32).tofile(folder / "obs.f32")
        single = [o[None].copy() for o in obs]

        actor = reference.actor
        inputs = ActorInputs(1, 1.0 / 40.0, history=reference.history, integral=integral,
                             settings=reference.integral_settings)
        allocation = (None if reference.allocation_settings is None
                      else MotorAllocation(1, 1.0 / 40.0, reference.allocation_settings))

        def network(r):
            with torch.no_grad():
                return actor.deterministic(torch.from_numpy(np.ascontiguousarray(r, np.float32))).numpy()

        def torch_step(x):  # what LearnedController does per step, without its 128-row blocks
            rows = inputs.rows(x.astype(np.float64) if integral else x)
            action = network(rows) if reference.mirror is None else averaged_actions(network, rows, reference.mirror)
            inputs.acted(action)
            return action if allocation is None else allocation.allocate(action, x)

        torch_us = _median_us(torch_step, single, args.calls)
        ort = session(onnx_path, threads=1)
        states = {i.name: np.full([1, i.shape[1]], 1.0 if i.name == ALLOCATION_INPUT else 0.0,
                                  np.float64 if i.type == "tensor(double)" else np.float32)
                  for i in ort.get_inputs() if i.name != "obs"}  # zeros at the start, the allocation's ones
        outputs = ["action", *(f"{k}_out" for k in states)]

        def ort_step(x):
            action, *after = ort.run(outputs, {"obs": x, **states})
            for key, value in zip(states, after):
                states[key] = value
            return action

        ort_us = _median_us(ort_step, single, args.calls)
        base = " ".join(CFLAGS[:2])
        rows = [(f"pytorch {torch.__version__}", torch_us), ("onnxruntime", ort_us)]
        rows.append((f"c, {base} (fmaf: a libm call)", _c_median_us(folder, list(CFLAGS), obs, args.calls)))
        rows.append((f"c, {base} -DQUADRL_POLICY_NO_FMA", _c_median_us(folder, [*CFLAGS, "-DQUADRL_POLICY_NO_FMA"], obs, args.calls)))
        c_native_us = _c_median_us(folder, [*CFLAGS, "-march=native"], obs, args.calls)
        rows.append((f"c, {base} -march=native", c_native_us))
        if allocation is not None:
            rows.append((f"c, {base} -march=native -DQUADRL_POLICY_NO_ALLOCATION",
                         _c_median_us(folder, [*CFLAGS, "-march=native", "-DQUADRL_POLICY_NO_ALLOCATION"], obs, args.calls)))
        if integral:
            rows.append((f"c, {base} -march=native -DQUADRL_POLICY_NO_INTEGRAL (network alone)",
                         _c_median_us(folder, [*CFLAGS, "-march=native", "-DQUADRL_POLICY_NO_INTEGRAL"], obs, args.calls)))

    hidden = [layer for layer in actor.body if isinstance(layer, torch.nn.Linear)]
    which = f"shipped {name} policy" if args.policy is None else f"{name} policy {args.policy}"
    print(f"{which}, {hidden[0].in_features}-{'-'.join(str(h.out_features) for h in hidden)}-4, "
          f"{'with the position integral' if integral else 'the network alone'}"
          f"{f', averaged over the {reference.symmetry} symmetry' if reference.mirror is not None else ''}, batch 1, one thread, "
          f"median of {args.calls} calls each")
    width = max(len(label) for label, _ in rows)
    for label, us in rows:
        print(f"{label:{width}s} {us:8.2f} us/step  ({torch_us / us:5.1f}x pytorch)")
    print(f"c_us_per_step: {c_native_us:.2f}")


if __name__ == "__main__":
    main()
