"""Export of the motor allocation (ONNX and C): a policy file that asks for one
(``motor_allocation``, :mod:`quadrl.policy.allocation`) exports with its eight doubles per vehicle
as a further state (ONNX ``allocation`` [N, 8] in, ``allocation_out`` out; C members and
``quadrl_policy_motor_allocation`` in that layout).

Checked: the interface and the constants in the files (from the policy file's settings); that the
allocated export's commands and state are the Python :class:`MotorAllocation`'s bit for bit, step
by step, on its own network's actions (:func:`~quadrl.deploy.parity.lockstep_allocation`) over
flights with one weak motor, for the three code paths (the adaptive window with the mirror
average, a network with the integral, the network alone) and the C build with ``-march=native``;
the same successes test by test in closed loop as the Python controller; ``allocation=False`` and
``-DQUADRL_POLICY_NO_ALLOCATION``; and one line for what cannot be exported."""

from __future__ import annotations

import json
import re

import numpy as np
import onnx
import pytest

from quadrl.cli import main
from quadrl.controllers.learned import LearnedController, shipped_policy_path
from quadrl.deploy import export
from quadrl.deploy.c_export import CFLAGS, CController, CPolicy, compile_shared
from quadrl.deploy.onnx_export import (ALLOCATION_INPUT, ALLOCATION_KEY, ALLOCATION_OUTPUT, OnnxController,
                                       onnx_metadata)
from quadrl.deploy.parity import lockstep_allocation, record_flights
from quadrl.eval.protocol import EvaluationConfig, fly_batch
from quadrl.pipeline.ship import save_with
from quadrl.policy.allocation import COMMAND_EPS, AllocationSettings

DT = 1.0 / 40.0
SETTINGS = {"gain_per_s": 0.5, "average_s": 0.1, "rate_gate": 1.0, "floor": 0.2}
"""A faster gain than the module's, so that the estimates move far within the short flights."""
WEAK = {"motor_fault": 0.4}
"""One motor at 40% (SPEC 10): the estimates must leave 1 for the check to mean anything."""


def _allocated(tmp_path, controller):
    path = tmp_path / f"{controller}-allocated.safetensors"
    save_with(shipped_policy_path(controller), controller, {"motor_allocation": SETTINGS}, path)
    return path


@pytest.fixture(scope="module")
def adaptive(tmp_path_factory):
    folder = tmp_path_factory.mktemp("allocated")
    path = _allocated(folder, "adaptive")
    files = {"policy": path, "folder": folder}
    for name, allocation in (("allocated", True), ("plain", False)):
        files[f"{name}.onnx"] = export("adaptive", "onnx", folder / f"{name}.onnx", policy=path, allocation=allocation)[0]
        source, header = export("adaptive", "c", folder / f"{name}.c", policy=path, allocation=allocation)
        files[f"{name}.c"], files[f"{name}.h"] = source, header
        files[f"{name}.lib"] = compile_shared(source, folder / f"lib{name}.so")
    return files


@pytest.fixture(scope="module")
def weak_flights(adaptive):
    return record_flights(LearnedController("adaptive", adaptive["policy"]), tests=8, task="waypoint", disturbances=WEAK)


def _c_steps(allocated: CPolicy, plain: CPolicy, n: int):
    allocated.reset(n)
    plain.reset(n)
    return (lambda obs: (allocated.act(obs), allocated.allocation())), plain.act


def _onnx_steps(allocated: OnnxController, plain: OnnxController, n: int):
    allocated.reset(n, DT)
    plain.reset(n, DT)

    def allocated_step(obs):
        sent = allocated.act(obs, None)
        return sent, allocated.allocation

    return allocated_step, (lambda obs: plain.act(obs, None))


def test_interface_and_constants(adaptive):
    model = onnx.load(str(adaptive["allocated.onnx"]))
    inputs = {v.name: (v.type.tensor_type.elem_type, [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim])
              for v in model.graph.input}
    assert inputs[ALLOCATION_INPUT] == (onnx.TensorProto.DOUBLE, ["N", 8])
    assert [v.name for v in model.graph.output][-1] == ALLOCATION_OUTPUT
    meta = onnx_metadata(adaptive["allocated.onnx"])
    constants = json.loads(meta[ALLOCATION_KEY])
    assert {k: constants[k] for k in SETTINGS} == SETTINGS and constants["command_eps"] == COMMAND_EPS
    assert constants["dt_s"] == DT and constants["state_size"] == 8 and constants["initial"] == 1.0
    assert "(p^2 + q^2) + r^2 <= G * G" in constants["rule"]
    assert json.loads(meta["quadrl.provenance"])["motor_allocation"] == {
        k: v for k, v in constants.items() if k not in ("input", "output")}
    assert ALLOCATION_KEY not in onnx_metadata(adaptive["plain.onnx"])
    assert ALLOCATION_INPUT not in {v.name for v in onnx.load(str(adaptive["plain.onnx"])).graph.input}

    h, c = adaptive["allocated.h"].read_text(), adaptive["allocated.c"].read_text()
    for macro, value in (("GAIN", 0.5), ("AVERAGE_S", 0.1), ("RATE_GATE", 1.0), ("FLOOR", 0.2), ("EPS", COMMAND_EPS)):
        assert float(re.search(rf"#define QUADRL_POLICY_ALLOCATION_{macro} (\S+)", h).group(1)) == value
    assert "double motor_efficiency[4];" in h and "double mean_command[4];" in h
    # the window keeps the network's action: the push comes before the allocation overwrites it
    assert c.index("window_push(s, seen, action);") < c.index("motor_allocation(s, obs, action);")
    assert "motor_allocation" not in adaptive["plain.c"].read_text()
    policy = CPolicy(adaptive["allocated.lib"])
    assert policy.has_allocation and policy.carries_allocation and not CPolicy(adaptive["plain.lib"]).carries_allocation
    policy.reset(3)
    assert np.array_equal(policy.allocation(), np.ones((3, 8)))


@pytest.mark.parametrize("runtime", ["c", "c-native", "onnx"])
def test_the_adaptive_exports_allocate_as_python_bit_for_bit(adaptive, weak_flights, runtime, tmp_path):
    """Over 8 waypoint flights with one motor at 0.4 (the window, the integral, the mirror average
    in front of it), every command sent and every state is the Python one, and the estimates move."""
    n, settings = weak_flights.obs.shape[1], AllocationSettings(**SETTINGS)
    if runtime == "onnx":
        steps = _onnx_steps(OnnxController(adaptive["allocated.onnx"]), OnnxController(adaptive["plain.onnx"]), n)
    else:
        flags = (*CFLAGS, "-march=native") if runtime == "c-native" else CFLAGS
        allocated = CPolicy(compile_shared(adaptive["allocated.c"], tmp_path / "liba.so", flags))
        plain = CPolicy(compile_shared(adaptive["plain.c"], tmp_path / "libp.so", flags))
        steps = _c_steps(allocated, plain, n)
    result = lockstep_allocation(settings, weak_flights.obs, DT, *steps)
    assert result["same"], result
    assert result["moved"] >= 0.3, result  # the weak motor's estimate went well below 1


@pytest.mark.parametrize("integral", [True, False])
def test_a_network_without_a_window_allocates_as_python(tmp_path, integral):
    """The fully-learned network with a motor allocation (with the integral and without: the two
    other code paths); the C build with -DQUADRL_POLICY_NO_ALLOCATION is the plain side."""
    path = _allocated(tmp_path, "fully-learned")
    source, _ = export("fully-learned", "c", tmp_path / "fl.c", policy=path, integral=integral)
    allocated = CPolicy(compile_shared(source, tmp_path / "libfl.so"))
    plain = CPolicy(compile_shared(source, tmp_path / "libflp.so", (*CFLAGS, "-DQUADRL_POLICY_NO_ALLOCATION")))
    assert allocated.has_allocation and plain.carries_allocation and not plain.has_allocation
    flights = record_flights(LearnedController("fully-learned", path, integral=integral), tests=8, task="waypoint",
                             disturbances=WEAK)
    n, settings = flights.obs.shape[1], AllocationSettings(**SETTINGS)
    c = lockstep_allocation(settings, flights.obs, DT, *_c_steps(allocated, plain, n))
    onnx_allocated = export("fully-learned", "onnx", tmp_path / "fl.onnx", policy=path, integral=integral)[0]
    onnx_plain = export("fully-learned", "onnx", tmp_path / "flp.onnx", policy=path, integral=integral, allocation=False)[0]
    o = lockstep_allocation(settings, flights.obs, DT, *_onnx_steps(OnnxController(onnx_allocated),
                                                                       OnnxController(onnx_plain), n))
    for result in (c, o):
        assert result["same"] and result["moved"] >= 0.3, result
    plain.reset(n)
    assert np.array_equal(plain.allocation(), np.ones((n, 8)))  # built without it, the state stays 1


@pytest.mark.parametrize("runtime", ["onnx", "c"])
def test_closed_loop_same_results_with_a_weak_motor(adaptive, runtime):
    tests = 64
    config = EvaluationConfig(task="waypoint", disturbances=WEAK, successes=tests, max_tests=tests)
    expected, _ = fly_batch(LearnedController("adaptive", adaptive["policy"]), config, 0, tests)
    exported = (OnnxController(adaptive["allocated.onnx"]) if runtime == "onnx"
                else CController(adaptive["allocated.lib"], "adaptive"))
    got, _ = fly_batch(exported, config, 0, tests)
    assert [r["success"] for r in got] == [r["success"] for r in expected]
    plain, _ = fly_batch(LearnedController("adaptive", adaptive["policy"], allocation=False), config, 0, tests)
    # the allocation changes the flights (else the check above would not see it)
    assert [r["success"] for r in plain] != [r["success"] for r in expected]


def test_what_cannot_be_exported_gets_one_line(adaptive, tmp_path, capsys):
    cascade = _allocated(tmp_path, "cascade")
    for fmt in ("onnx", "c"):
        with pytest.raises(ValueError, match="asks a cascade for a motor allocation .* --no-allocation"):
            export("cascade", fmt, tmp_path / f"cascade.{fmt}", policy=cascade)
    export("cascade", "onnx", tmp_path / "cascade.onnx", policy=cascade, allocation=False)  # without it, it exports
    with pytest.raises(ValueError, match="safetensors policy file keeps the motor allocation"):
        export("adaptive", "safetensors", tmp_path / "x.safetensors", policy=adaptive["policy"], allocation=False)
    with pytest.raises(ValueError, match="allocation = 1 must be True or False"):
        export("adaptive", "onnx", tmp_path / "x.onnx", policy=adaptive["policy"], allocation=1)
    with pytest.raises(ValueError, match="steps its motor allocation at dt = 0.025"):
        OnnxController(export("fully-learned", "onnx", tmp_path / "fl.onnx", policy=_allocated(tmp_path, "fully-learned"),
                              integral=False)[0]).reset(2, 0.01)
    out = tmp_path / "cli.onnx"
    assert main(["export", "--controller", "adaptive", "--policy", str(adaptive["policy"]), "--format", "onnx",
                 "--no-allocation", "--out", str(out)]) == 0
    assert ALLOCATION_KEY not in onnx_metadata(out)
    capsys.readouterr()


@pytest.mark.parametrize("options", [{"yaw_free": True}, {"band": 0.05}, {"yaw_free": True, "band": 0.05, "gain_per_s": 0.5}])
def test_the_rules_options_export_bit_for_bit(tmp_path, options):
    """``yaw_free`` and ``band`` (off in the shipped file; benchmarks/allocation_costs.py measures
    them) step the same in C (the tested flags and -march=native) and ONNX as in Python."""
    path = tmp_path / "options.safetensors"
    save_with(shipped_policy_path("fully-learned"), "fully-learned", {"motor_allocation": {**SETTINGS, **options}}, path)
    settings = AllocationSettings(**{**SETTINGS, **options})
    flights = record_flights(LearnedController("fully-learned", path), tests=8, task="waypoint", disturbances=WEAK)
    n = flights.obs.shape[1]
    source, header = export("fully-learned", "c", tmp_path / "o.c", policy=path)
    assert ("QUADRL_POLICY_ALLOCATION_BAND" in header.read_text()) == bool(options.get("band"))
    assert ("yaw pattern" in source.read_text()) == bool(options.get("yaw_free"))
    for flags in (CFLAGS, (*CFLAGS, "-march=native")):
        allocated = CPolicy(compile_shared(source, tmp_path / "libo.so", flags))
        plain = CPolicy(compile_shared(source, tmp_path / "libop.so", (*flags, "-DQUADRL_POLICY_NO_ALLOCATION")))
        result = lockstep_allocation(settings, flights.obs, DT, *_c_steps(allocated, plain, n))
        assert result["same"] and result["moved"] >= 0.2, (flags, result)
    onnx_allocated = export("fully-learned", "onnx", tmp_path / "o.onnx", policy=path)[0]
    onnx_plain = export("fully-learned", "onnx", tmp_path / "op.onnx", policy=path, allocation=False)[0]
    result = lockstep_allocation(settings, flights.obs, DT, *_onnx_steps(OnnxController(onnx_allocated),
                                                                            OnnxController(onnx_plain), n))
    assert result["same"] and result["moved"] >= 0.2, result
    constants = json.loads(onnx_metadata(onnx_allocated)[ALLOCATION_KEY])
    assert constants["band"] == settings.band and constants["yaw_free"] == settings.yaw_free
