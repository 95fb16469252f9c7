"""ONNX export and ``quadrl export``: the graph's interface and provenance, byte-identical files for
the same input, parity with the PyTorch actor on 10 000 observations (recorded flights, random,
edges), the same successes test by test on 100 payload courses, and one clear line for bad input.

The default graph flies what ``LearnedController(name)`` flies: it carries the position integral
as an explicit float64 state (``state`` [N, 3] in, ``state_out`` out); flown step by step over
recorded flights and held offsets, its integral is the Python one bit for bit and its actions
agree within TOLERANCE. ``export(..., integral=False)`` is the network alone (``obs`` ->
``action``), as ``LearnedController(name, integral=False)``."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch

from quadrl.cli import main
from quadrl.controllers.base import Targets
from quadrl.controllers.learned import PAPER_LEARNED, LearnedController, shipped_policy_path
from quadrl.deploy import export
from quadrl.deploy.onnx_export import (GAINS_KEY, INTEGRAL_KEY, OPSET, PROVENANCE_KEY, RATE_KEY, OnnxController,
                                       onnx_metadata, session, to_onnx)
from quadrl.deploy.parity import observation_set, offset_sequences, record_flights, replay, synthetic_observations
from quadrl.deploy.policy import ExportedPolicy, layers_of
from quadrl.io import file_sha256
from quadrl.eval.protocol import EvaluationConfig, fly_batch
from quadrl.policy.actor import Actor
from quadrl.policy.integral import (POSITION_INTEGRAL_GAIN, POSITION_INTEGRAL_LIMIT_M,
                                                  POSITION_INTEGRAL_RADIUS_M, PositionIntegral)

TOLERANCE = 1e-5
DT = 1.0 / 40.0
NETWORK_OPS = ["Gemm", "Relu", "Gemm", "Relu", "Gemm", "Tanh", "Clip"]


@pytest.fixture(scope="module")
def onnx_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx")
    return {name: export(name, "onnx", folder / f"{name}.onnx")[0] for name in PAPER_LEARNED}


@pytest.fixture(scope="module")
def plain_files(tmp_path_factory):
    """``integral=False``: the network alone."""
    folder = tmp_path_factory.mktemp("plain")
    return {name: export(name, "onnx", folder / f"{name}-plain.onnx", integral=False)[0] for name in PAPER_LEARNED}


@pytest.fixture(scope="module")
def reference():
    return {name: LearnedController(name) for name in PAPER_LEARNED}


@pytest.fixture(scope="module")
def flights(reference):
    return {name: record_flights(reference[name], tests=16) for name in PAPER_LEARNED}


def _values(values) -> list[tuple]:
    return [(v.name, v.type.tensor_type.elem_type, v.type.tensor_type.shape.dim[0].dim_param,
             v.type.tensor_type.shape.dim[1].dim_value) for v in values]


def test_graph_interface_opset_and_provenance(onnx_files, plain_files, reference):
    single, double = onnx.TensorProto.FLOAT, onnx.TensorProto.DOUBLE
    for files, integral in ((onnx_files, True), (plain_files, False)):
        for name, path in files.items():
            model = onnx.load(str(path))
            onnx.checker.check_model(model)
            assert [o.version for o in model.opset_import if o.domain == ""] == [OPSET]
            inputs, outputs = [("obs", single, "N", 12)], [("action", single, "N", 4)]
            if integral:
                inputs.append(("state", double, "N", 3))
                outputs.append(("state_out", double, "N", 3))
            assert _values(model.graph.input) == inputs and _values(model.graph.output) == outputs
            ops = [n.op_type for n in model.graph.node]
            assert ops[-len(NETWORK_OPS):] == NETWORK_OPS and (len(ops) > len(NETWORK_OPS)) == integral
            meta = onnx_metadata(path)
            provenance = json.loads(meta[PROVENANCE_KEY])
            assert provenance["controller"] == name
            assert provenance["policy_sha256"] == file_sha256(shipped_policy_path(name))
            assert provenance["policy_metadata"]["controller"] == name
            assert provenance["quadrl_version"] and len(provenance["commit"]) >= 7
            if name == "cascade":
                assert json.loads(meta[GAINS_KEY])["gains"] == reference[name].pid.gains.to_dict()["gains"]
            else:
                assert GAINS_KEY not in meta
            assert (INTEGRAL_KEY in meta) == integral and ("position_integral" in provenance) == integral
            assert (RATE_KEY in meta) == (integral or name == "cascade")


def test_the_graph_says_how_its_integral_is_computed(onnx_files):
    for name, path in onnx_files.items():
        meta = onnx_metadata(path)
        constants = json.loads(meta[INTEGRAL_KEY])
        assert constants["enabled"] is True and float(meta[RATE_KEY]) == 40.0
        assert (constants["gain_per_s"], constants["radius_m"], constants["limit_m"], constants["dt_s"]) == (
            POSITION_INTEGRAL_GAIN, POSITION_INTEGRAL_RADIUS_M, POSITION_INTEGRAL_LIMIT_M, DT)
        assert (constants["input"], constants["output"], constants["precision"]) == ("state", "state_out", "float64")
        provenance = json.loads(meta[PROVENANCE_KEY])
        assert provenance["position_integral"]["rule"] == constants["rule"]
        doc = onnx.load(str(path)).doc_string
        assert "state_out" in doc and "I <- I + e * (K * dt); then each entry I <- clip(I, -L, L)" in doc
        assert (f"K = {POSITION_INTEGRAL_GAIN!r} 1/s, R = {POSITION_INTEGRAL_RADIUS_M!r} m, "
                f"L = {POSITION_INTEGRAL_LIMIT_M!r} m") in doc
        assert "replaced by float32(e + I)" in doc and "velocity PID reads the unshifted" in doc


def test_same_input_gives_byte_identical_files(onnx_files, plain_files, tmp_path):
    for name in ("fully-learned", "cascade"):
        again = export(name, "onnx", tmp_path / f"{name}-again.onnx")[0]
        assert again.read_bytes() == onnx_files[name].read_bytes()
        again = export(name, "onnx", tmp_path / f"{name}-plain-again.onnx", integral=False)[0]
        assert again.read_bytes() == plain_files[name].read_bytes()
    assert main(["export", "--controller", "cascade", "--format", "onnx", "--out", str(tmp_path / "cli.onnx")]) == 0
    assert (tmp_path / "cli.onnx").read_bytes() == onnx_files["cascade"].read_bytes()  # the default: with the integral


def test_onnxruntime_matches_pytorch_on_10000_observations(plain_files, reference, flights):
    for name in PAPER_LEARNED:
        obs = observation_set(flights[name])
        assert obs.shape == (10_000, 12) and np.all(np.isfinite(obs))
        with torch.no_grad():
            expected = reference[name].actor.deterministic(torch.as_tensor(obs)).numpy()
        got = OnnxController(plain_files[name]).policy(obs)
        assert got.dtype == np.float32 and got.shape == (10_000, 4)
        assert np.abs(got - expected).max() <= TOLERANCE, name
        assert np.all(np.abs(got) <= 1.0)


def test_the_integral_graph_matches_python_for_any_state(onnx_files, reference, flights):
    """One call of the graph on 10 000 observations (recorded, random, edges) with random
    integrals (zeros and +-L among them): state_out is PositionIntegral's update bit for bit, and
    the action is the PyTorch network of the shifted observation within TOLERANCE."""
    obs = observation_set(flights["fully-learned"])
    rng = np.random.default_rng(9)
    state = rng.uniform(-POSITION_INTEGRAL_LIMIT_M, POSITION_INTEGRAL_LIMIT_M, (len(obs), 3))
    state[:100] = 0.0
    state[100:200] = POSITION_INTEGRAL_LIMIT_M * rng.choice([-1.0, 1.0], (100, 3))
    integral = PositionIntegral(len(obs), DT)
    integral.value[:] = state
    shifted = integral.shift(obs.astype(np.float64))
    for name, path in onnx_files.items():
        action, state_out = OnnxController(path).step(obs, state)
        assert state_out.dtype == np.float64 and np.array_equal(state_out, integral.value)
        with torch.no_grad():
            network = reference[name].actor.deterministic(torch.as_tensor(shifted)).numpy()
        assert np.abs(action - network).max() <= TOLERANCE, name
        assert np.all(np.abs(action) <= 1.0)


def _fly(controller, obs_steps, yaw_steps=None):
    """Actions and integrals of an OnnxController (integral: its state array) or a
    LearnedController (its PositionIntegral's value) over the observations ``(T, N, 12)``."""
    def integral(c):
        return c.integral if isinstance(c.integral, np.ndarray) else c.integral.value

    return replay(controller, obs_steps, DT, yaw_steps, integral)


def test_onnx_flies_as_the_learned_controller_step_by_step(onnx_files, reference, flights):
    """OnnxController (the graph with its state fed back; for the cascade, the velocity PID beside
    it reading the unshifted observation) against LearnedController, step by step: over the
    recorded payload flights (16 courses each) and over offsets held until the integral
    saturates. The integral is the same bits at every step, the actions agree within TOLERANCE."""
    for name in PAPER_LEARNED:
        controller = OnnxController(onnx_files[name])
        recorded = flights[name]
        got, integral = _fly(controller, recorded.obs, recorded.target_yaw)
        assert np.array_equal(integral, recorded.integral), name
        assert np.abs(got - recorded.actions).max() <= TOLERANCE, name
        assert np.abs(recorded.integral).max() > 0.01, name

        offsets = offset_sequences()
        expected, expected_integral = _fly(reference[name], offsets)
        got, integral = _fly(controller, offsets)
        assert np.array_equal(integral, expected_integral), name
        assert np.abs(got - expected).max() <= TOLERANCE, name
        assert np.abs(integral).max() == POSITION_INTEGRAL_LIMIT_M


def test_the_network_alone_flies_as_the_controller_without_integral(plain_files):
    """``integral=False``: the graph of the network alone, flown as LearnedController(name,
    integral=False) flies (its own recorded flights)."""
    for name in PAPER_LEARNED:
        own = record_flights(LearnedController(name, integral=False), tests=8)
        controller = OnnxController(plain_files[name])
        n = own.obs.shape[1]
        controller.reset(n, DT)
        assert controller.integral is None
        for t in range(len(own.obs)):
            action = controller.act(own.obs[t], Targets(np.zeros((n, 3)), own.target_yaw[t], np.zeros(n, bool)))
            assert np.abs(action - own.actions[t]).max() <= TOLERANCE, (name, t)


def test_the_integral_graph_refuses_another_rate_and_a_stateless_call(onnx_files, plain_files):
    controller = OnnxController(onnx_files["fully-learned"])
    with pytest.raises(ValueError, match="40 Hz"):
        controller.reset(2, 0.01)
    with pytest.raises(ValueError, match="step\\(obs, state\\)"):
        controller.policy(np.zeros((2, 12), np.float32))
    OnnxController(plain_files["fully-learned"]).reset(2, 0.01)  # the network alone has no period


def test_other_network_sizes_export_too(tmp_path):
    """The paper's 400-300 actor (SPEC 7), exported from an untrained network, on observations of
    flight size (for inputs of 1e3 PyTorch's own float32 result depends on how its kernel splits
    the 400- and 300-long sums: 2e-5 apart from onnxruntime there)."""
    torch.manual_seed(0)
    actor = Actor(12, 4, (400, 300))
    provenance = {"controller": "fully-learned", "policy_sha256": "0" * 64}
    path = tmp_path / "paper_size.onnx"
    path.write_bytes(to_onnx(ExportedPolicy("fully-learned", layers_of(actor), None, provenance)))
    obs = synthetic_observations(5000, seed=5)[:2000]  # the flight-range part
    with torch.no_grad():
        expected = actor.deterministic(torch.as_tensor(obs)).numpy()
    assert np.abs(session(path).run(["action"], {"obs": obs})[0] - expected).max() <= TOLERANCE


@pytest.mark.parametrize("name", PAPER_LEARNED)
def test_closed_loop_same_successes_on_100_payload_courses(onnx_files, reference, name):
    config = EvaluationConfig(task="payload", successes=100, max_tests=100)
    expected, _ = fly_batch(reference[name], config, 0, 100)
    got, _ = fly_batch(OnnxController(onnx_files[name]), config, 0, 100)
    assert [r["success"] for r in got] == [r["success"] for r in expected]
    assert sum(r["success"] for r in expected) >= 50  # a controller that fails everything cannot match


# ------------------------------------------------------------------------------------------- CLI
def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    return err


def test_cli_rejects_unknown_format_and_controller(tmp_path, capsys):
    for bad in (["--controller", "cascade", "--format", "tflite"], ["--controller", "pose-pid", "--format", "onnx"]):
        with pytest.raises(SystemExit) as exit_:
            main(["export", *bad, "--out", str(tmp_path / "x.onnx")])
        assert exit_.value.code == 2
        assert "invalid choice" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_cli_rejects_bad_policy_files(tmp_path, capsys):
    suffix = shipped_policy_path("cascade").suffix
    empty = tmp_path / f"empty{suffix}"
    empty.write_bytes(b"")
    corrupt = tmp_path / f"corrupt{suffix}"
    corrupt.write_bytes(b"\x00not a policy\xff" * 64)
    cases = [
        (tmp_path / f"missing{suffix}", "does not exist"),
        (empty, "empty"),
        (corrupt, str(corrupt)),
    ]
    for fmt in ("onnx", "c"):
        for path, says in cases:
            out = tmp_path / "out" / ("p.onnx" if fmt == "onnx" else "p.c")
            assert main(["export", "--controller", "cascade", "--policy", str(path), "--format", fmt, "--out", str(out)]) == 2
            line = _error_line(capsys)
            assert line.startswith("quadrl export: error:") and says in line and str(path) in line
            assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_cli_rejects_a_policy_of_another_controller(tmp_path, capsys):
    other = shipped_policy_path("fully-learned")
    assert main(["export", "--controller", "cascade", "--policy", str(other), "--format", "onnx",
                 "--out", str(tmp_path / "p.onnx")]) == 2
    line = _error_line(capsys)
    assert "'fully-learned' policy, not a 'cascade' one" in line and str(other) in line
    assert not (tmp_path / "p.onnx").exists()


def test_cli_checks_the_output_before_reading_the_policy(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    a_folder = tmp_path / "folder.onnx"
    a_folder.mkdir()
    missing_policy = str(tmp_path / "missing.pt")
    for fmt, out, says in [("onnx", a_file / "p.onnx", "is a file, not a folder"), ("onnx", a_folder, "is a folder"),
                           ("c", a_file / "p.c", "is a file, not a folder"), ("c", tmp_path / "p.txt", "a .c file")]:
        # The policy is missing too: the output's error comes first, before any work.
        assert main(["export", "--controller", "fully-learned", "--policy", missing_policy, "--format", fmt,
                     "--out", str(out)]) == 2
        line = _error_line(capsys)
        assert says in line and "missing.pt" not in line, line
