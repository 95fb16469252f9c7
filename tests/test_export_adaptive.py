"""Export of the adaptive controller (ONNX and C): its window of recent observations and actions
is state the exports carry beside the position integral (:mod:`quadrl.deploy.policy`).

Checked: the interface (ONNX ``window`` [N, 16K+1] in and ``window_out`` out, C members and
``quadrl_policy_window`` in that layout), the layout and period rule in the files from the Python
constants, byte-identical files, the network against PyTorch on the full input row, one step at a
time against :class:`~quadrl.policy.inputs.ActorInputs` over recorded payload flights
(:func:`~quadrl.deploy.parity.shadow_window`: the window's observations the same bits, the actions
within TOLERANCE), the same successes test by test in closed loop, the control rate (40 Hz by
default, ``control_hz=100`` and ``-DQUADRL_POLICY_DT_S``), ``K = 0`` and ``integral=False``, and
one clear line for a bad rate."""

from __future__ import annotations

import json
import re

import numpy as np
import onnx
import pytest
import torch

from quadrl.cli import main
from quadrl.controllers.learned import LearnedController
from quadrl.deploy import export
from quadrl.deploy.c_export import CFLAGS, CController, CPolicy, compile_shared, to_c
from quadrl.deploy.onnx_export import (RATE_KEY, WINDOW_INPUT, WINDOW_KEY, WINDOW_OUTPUT, OnnxController,
                                       onnx_metadata, to_onnx)
from quadrl.deploy.parity import (c_window_step, onnx_window_step, record_flights, shadow_window,
                                  synthetic_observations, window_state)
from quadrl.deploy.policy import ExportedPolicy, layers_of, read_policy
from quadrl.eval.protocol import EvaluationConfig, fly_batch
from quadrl.policy.actor import Actor
from quadrl.policy.history import PERIOD_SCALE_S, input_width, period_entry
from quadrl.policy.inputs import ActorInputs

TOLERANCE = 1e-5
DT = 1.0 / 40.0


@pytest.fixture(scope="module")
def reference():
    return LearnedController("adaptive")


@pytest.fixture(scope="module")
def history(reference):
    return reference.history


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("adaptive")
    onnx_path = export("adaptive", "onnx", folder / "adaptive.onnx")[0]
    source, header = export("adaptive", "c", folder / "adaptive.c")
    library = compile_shared(source, folder / "libadaptive.so")
    return {"onnx": onnx_path, "c": source, "h": header, "lib": library, "folder": folder}


@pytest.fixture(scope="module")
def flights(reference):
    return record_flights(reference, tests=8)


def test_interface_layout_and_provenance(files, reference, history):
    size = 16 * history + 1
    model = onnx.load(str(files["onnx"]))
    shapes = {v.name: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim] for v in model.graph.input}
    # the shipped file flies the motor allocation too (tests/test_export_allocation.py checks it)
    assert shapes == {"obs": ["N", 12], "state": ["N", 3], WINDOW_INPUT: ["N", size], "allocation": ["N", 8]}
    assert [v.name for v in model.graph.output] == ["action", "state_out", WINDOW_OUTPUT, "allocation_out"]
    meta = onnx_metadata(files["onnx"])
    window = json.loads(meta[WINDOW_KEY])
    assert window["history"] == history and window["input_size"] == input_width(history) == 12 + 16 * history + 1
    assert window["state_size"] == size and window["dt_s"] == DT and meta[RATE_KEY] == "40.0"
    assert window["period"] == float(np.float32(DT / PERIOD_SCALE_S)) == 1.0
    assert "newest first" in window["rule"] and f"o_t {history} times and actions 0" in window["rule"]
    provenance = json.loads(meta["quadrl.provenance"])
    assert provenance["controller"] == "adaptive" and provenance["history_window"] == {
        k: v for k, v in window.items() if k not in ("input", "output")}

    h, c = files["h"].read_text(), files["c"].read_text()
    assert f"float window_obs[{history}][12];" in h and f"float window_act[{history}][4];" in h
    assert f"#define QUADRL_POLICY_INPUT_SIZE {input_width(history)}" in h
    assert f"#define QUADRL_POLICY_WINDOW_SIZE {size}" in h and f"#define QUADRL_POLICY_HISTORY {history}" in h
    assert float(re.search(r"#define QUADRL_POLICY_PERIOD_SCALE_S (\S+)", h).group(1)) == PERIOD_SCALE_S
    assert window["rule"].split(";")[0] in h.replace("\n * ", " ")
    assert "window_push(s, seen, action);" in c and "position_integral_input(s, obs, seen);" in c
    policy = CPolicy(files["lib"])
    assert (policy.history, policy.input_size, policy.dt_s, policy.has_integral) == (history, input_width(history), DT, True)
    # The policy file's own integral constants (the shipped adaptive flies R = L = 0.6 m and the
    # speed condition S = 0.2 m/s) are the export's.
    settings = reference.integral_settings
    assert settings.speed_m_s is not None
    for macro, value in (("RADIUS_M", settings.radius_m), ("LIMIT_M", settings.limit_m), ("GAIN", settings.gain_per_s),
                         ("SPEED_M_S", settings.speed_m_s)):
        assert float(re.search(rf"#define QUADRL_POLICY_POSITION_INTEGRAL_{macro} (\S+)", h).group(1)) == value
    assert "<= QUADRL_POLICY_POSITION_INTEGRAL_SPEED_M_S" in c and f"S = {settings.speed_m_s!r} m/s" in h
    integral = json.loads(meta["quadrl.position_integral"])
    assert (integral["radius_m"], integral["limit_m"], integral["speed_m_s"]) == (
        settings.radius_m, settings.limit_m, settings.speed_m_s)
    assert "|u| <= S" in integral["rule"]


def test_compiles_strictly_and_files_are_byte_identical(files, tmp_path):
    for flags in (CFLAGS, (*CFLAGS, "-march=native"), (*CFLAGS, "-DQUADRL_POLICY_NO_INTEGRAL")):
        compile_shared(files["c"], tmp_path / "lib.so", flags)
    again = export("adaptive", "onnx", tmp_path / "again.onnx")[0]
    assert again.read_bytes() == files["onnx"].read_bytes()
    source, header = export("adaptive", "c", tmp_path / "adaptive.c")
    assert source.read_bytes() == files["c"].read_bytes() and header.read_bytes() == files["h"].read_bytes()


def test_network_matches_pytorch_on_full_rows(files, reference, flights, history):
    """The C network and the ONNX graph's network (a first step: the window is the observation
    K times) against PyTorch, on rows recorded in flight and random ones."""
    inputs = ActorInputs(flights.obs.shape[1], DT, history=history, integral=True, settings=reference.integral_settings)
    rows = []
    for obs in flights.obs[:200]:
        rows.append(inputs.rows(obs.astype(np.float64)))
        with torch.no_grad():
            inputs.acted(reference.actor.deterministic(torch.as_tensor(rows[-1])).numpy())
    rows = np.concatenate(rows)
    rng = np.random.default_rng(3)
    rows = np.concatenate([rows, rng.normal(0.0, 0.5, (500, rows.shape[1])).astype(np.float32)])
    with torch.no_grad():
        expected = reference.actor.deterministic(torch.as_tensor(rows)).numpy()
    assert np.abs(CPolicy(files["lib"]).network(rows) - expected).max() <= TOLERANCE
    with pytest.raises(ValueError, match=f"rows of {input_width(history)}"):
        CPolicy(files["lib"]).network(rows[:, :12])


def test_one_step_at_a_time_as_the_python_inputs(files, reference, flights, history):
    """Over 8 recorded payload flights (about 500 steps), each step from the same window: the window's
    observations and flags are the same bits, the actions and the window's actions within TOLERANCE."""
    policy = CPolicy(files["lib"])
    policy.reset(flights.obs.shape[1])
    c = shadow_window(reference, flights.obs, DT, c_window_step(policy))
    controller = OnnxController(files["onnx"])
    controller.reset(flights.obs.shape[1], DT)
    o = shadow_window(reference, flights.obs, DT, onnx_window_step(controller))
    for result in (c, o):
        assert result["same_observations"] and result["action"] <= TOLERANCE and result["window_action"] <= TOLERANCE
    # The flights hold steps where the speed condition decides (inside R, faster than S) and steps
    # where it lets the integral wind up, so the same bits above cover it both ways.
    settings = reference.integral_settings
    e, u = flights.obs[..., 0:3].astype(np.float64), flights.obs[..., 6:9].astype(np.float64)
    near = np.linalg.norm(e, axis=-1) <= settings.radius_m
    fast = np.linalg.norm(u, axis=-1) > settings.speed_m_s
    assert (near & fast).sum() >= 50 and (near & ~fast).sum() >= 50, ((near & fast).sum(), (near & ~fast).sum())
    # The first step's window is the observation K times and actions 0, as in Python.
    policy.reset(4)
    obs = synthetic_observations(1000, seed=1)[:4]
    policy.act(obs)
    inputs = ActorInputs(4, DT, history=history, integral=True, settings=reference.integral_settings)
    with torch.no_grad():
        inputs.acted(reference.actor.deterministic(torch.as_tensor(inputs.rows(obs.astype(np.float64)))).numpy())
    window = policy.window()
    assert np.array_equal(window[:, : 12 * history], window_state(inputs)[:, : 12 * history])
    assert np.all(window[:, 12 * history + 4 : -1] == 0.0) and np.all(window[:, -1] == 1.0)


@pytest.mark.parametrize("runtime", ["onnx", "c"])
def test_closed_loop_same_results_on_payload_courses(files, reference, runtime):
    tests = 100
    config = EvaluationConfig(task="payload", successes=tests, max_tests=tests)
    expected, _ = fly_batch(reference, config, 0, tests)
    exported = OnnxController(files["onnx"]) if runtime == "onnx" else CController(files["lib"], "adaptive")
    got, _ = fly_batch(exported, config, 0, tests)
    assert [r["success"] for r in got] == [r["success"] for r in expected]
    assert sum(r["success"] for r in expected) >= tests // 2  # a controller that fails everything cannot match


def test_another_control_rate(files, reference, history, tmp_path):
    """``control_hz=100`` bakes dt = 0.01 s into the window's period entry and the integral; the
    default C file built with -DQUADRL_POLICY_DT_S=0.01 is the same controller; both refuse
    another rate, and fly the agile set at 100 Hz as the Python controller does."""
    fast_onnx = export("adaptive", "onnx", tmp_path / "fast.onnx", control_hz=100)[0]
    meta = onnx_metadata(fast_onnx)
    assert meta[RATE_KEY] == "100.0" and json.loads(meta[WINDOW_KEY])["period"] == float(period_entry(0.01))
    built = CPolicy(compile_shared(files["c"], tmp_path / "lib100.so", (*CFLAGS, "-DQUADRL_POLICY_DT_S=0.01")))
    fast_source, _ = export("adaptive", "c", tmp_path / "fast.c", control_hz=100)
    exported = CPolicy(compile_shared(fast_source, tmp_path / "libfast.so"))
    assert built.dt_s == exported.dt_s == 0.01
    obs = record_flights(reference, tests=4).obs[:150]
    for policy in (built, exported):
        policy.reset(obs.shape[1])
        result = shadow_window(reference, obs, 0.01, c_window_step(policy))
        assert result["same_observations"] and result["action"] <= TOLERANCE
    with pytest.raises(ValueError, match="40 Hz"):
        OnnxController(files["onnx"]).reset(2, 0.01)
    with pytest.raises(ValueError, match="100 Hz"):
        CController(tmp_path / "libfast.so").reset(2, DT)
    config = EvaluationConfig(task="waypoint", vehicles="agile-waypoint", control_hz=100.0, successes=32, max_tests=32)
    expected, _ = fly_batch(reference, config, 0, 32)
    got, _ = fly_batch(OnnxController(fast_onnx), config, 0, 32)
    assert [r["success"] for r in got] == [r["success"] for r in expected] and sum(r["success"] for r in got) >= 16


def test_without_history_and_without_integral(tmp_path):
    """``K = 0`` (the ablation): no window state, the network reads the observation and the
    period; ``integral=False``: the window holds the unshifted observations. An untrained actor."""
    torch.manual_seed(0)
    for k in (0, 1, 3):
        actor = Actor(input_width(k), 4, (32, 32))
        provenance = {"controller": "adaptive", "policy_file": "none", "policy_sha256": "0" * 64, "commit": "test"}
        for integral in (True, False):
            policy = ExportedPolicy("adaptive", layers_of(actor, input_width(k)), None, provenance, integral, k)
            model = onnx.load_from_string(to_onnx(policy))
            names = [v.name for v in model.graph.input]
            assert names == ["obs", *(["state"] if integral else []), *([WINDOW_INPUT] if k else [])]
            stem = f"k{k}_{int(integral)}"
            header, source = to_c(policy, stem)
            (tmp_path / f"{stem}.h").write_text(header)
            (tmp_path / f"{stem}.c").write_text(source)
            c = CPolicy(compile_shared(tmp_path / f"{stem}.c", tmp_path / f"lib{stem}.so"))
            (tmp_path / f"{stem}.onnx").write_bytes(to_onnx(policy))
            onnx_controller = OnnxController(tmp_path / f"{stem}.onnx")
            obs = synthetic_observations(2000, seed=k)[:800].reshape(40, 20, 12)  # flight-size ones
            n = obs.shape[1]
            inputs = ActorInputs(n, DT, history=k, integral=integral)
            c.reset(n)
            onnx_controller.reset(n, DT)
            for step in obs:
                with torch.no_grad():
                    expected = actor.deterministic(torch.as_tensor(inputs.rows(step.astype(np.float64)))).numpy()
                inputs.acted(expected)
                got_c = c.act(step)
                got_onnx = onnx_controller.act(step, None)
                assert np.abs(got_c - expected).max() <= TOLERANCE and np.abs(got_onnx - expected).max() <= TOLERANCE
                if k:  # the window's observations do not depend on the actions: the same bits
                    assert np.array_equal(c.window()[:, : 12 * k], window_state(inputs)[:, : 12 * k])


def test_bad_control_rates_get_one_line(tmp_path, capsys):
    for bad in ("0", "-40", "2000", "nan"):
        assert main(["export", "--controller", "adaptive", "--format", "onnx", "--control-hz", bad,
                     "--out", str(tmp_path / "a.onnx")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--control-hz" in err and "[1, 1000]" in err
    with pytest.raises(ValueError, match=r"control_hz = 0 must be a control rate in \[1, 1000\] Hz"):
        read_policy("adaptive", control_hz=0)
    with pytest.raises(ValueError, match="has no control period"):
        read_policy("fully-learned", integral=False, control_hz=100)
    with pytest.raises(ValueError, match="--control-hz is for onnx and c"):
        export("adaptive", "safetensors", tmp_path / "a.safetensors", control_hz=100)
    assert not list(tmp_path.iterdir())
