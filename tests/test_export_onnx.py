"""ONNX export and ``quadrl export``: the graph's interface and provenance, byte-identical files for
the same input, parity with the PyTorch actor on 10 000 observations (recorded flights, random,
edges), the same successes test by test on 100 payload courses, and one clear line for bad input."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch

from quadrl.cli import main
from quadrl.controllers.base import Targets
from quadrl.controllers.learned import LearnedController, shipped_policy_path
from quadrl.deploy import EXPORTABLE, export
from quadrl.deploy.onnx_export import GAINS_KEY, OPSET, PROVENANCE_KEY, OnnxController, onnx_metadata, session, to_onnx
from quadrl.deploy.parity import observation_set, record_flights, synthetic_observations
from quadrl.deploy.policy import ExportedPolicy, file_sha256, layers_of
from quadrl.rl.sac import Actor
from quadrl.eval.protocol import EvaluationConfig, fly_batch

TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def onnx_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx")
    return {name: export(name, "onnx", folder / f"{name}.onnx")[0] for name in EXPORTABLE}


@pytest.fixture(scope="module")
def reference():
    return {name: LearnedController(name) for name in EXPORTABLE}


@pytest.fixture(scope="module")
def flights(reference):
    return {name: record_flights(reference[name], tests=16) for name in EXPORTABLE}


def test_graph_interface_opset_and_provenance(onnx_files, reference):
    for name, path in onnx_files.items():
        model = onnx.load(str(path))
        onnx.checker.check_model(model)
        assert [o.version for o in model.opset_import if o.domain == ""] == [OPSET]
        (inp,), (out,) = model.graph.input, model.graph.output
        assert inp.name == "obs" and out.name == "action"
        for value, width in ((inp, 12), (out, 4)):
            assert value.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
            dims = value.type.tensor_type.shape.dim
            assert dims[0].dim_param == "N" and dims[1].dim_value == width
        assert [n.op_type for n in model.graph.node] == ["Gemm", "Relu", "Gemm", "Relu", "Gemm", "Tanh", "Clip"]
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


def test_same_input_gives_byte_identical_files(onnx_files, tmp_path):
    for name in ("fully-learned", "cascade"):
        again = export(name, "onnx", tmp_path / f"{name}-again.onnx")[0]
        assert again.read_bytes() == onnx_files[name].read_bytes()
    assert main(["export", "--controller", "cascade", "--format", "onnx", "--out", str(tmp_path / "cli.onnx")]) == 0
    assert (tmp_path / "cli.onnx").read_bytes() == onnx_files["cascade"].read_bytes()


def test_onnxruntime_matches_pytorch_on_10000_observations(onnx_files, reference, flights):
    for name in EXPORTABLE:
        obs = observation_set(flights[name])
        assert obs.shape == (10_000, 12) and np.all(np.isfinite(obs))
        with torch.no_grad():
            expected = reference[name].actor.deterministic(torch.as_tensor(obs)).numpy()
        got = OnnxController(onnx_files[name]).policy(obs)
        assert got.dtype == np.float32 and got.shape == (10_000, 4)
        assert np.abs(got - expected).max() <= TOLERANCE, name
        assert np.all(np.abs(got) <= 1.0)


def test_onnx_cascade_replays_the_recorded_flights(onnx_files, flights):
    """The ONNX cascade (graph + the velocity PID from its metadata) gives the motor actions the
    PyTorch cascade gave, step by step."""
    recorded = flights["cascade"]
    controller = OnnxController(onnx_files["cascade"])
    n = recorded.obs.shape[1]
    controller.reset(n, 1.0 / 40.0)
    for t in range(len(recorded.obs)):
        action = controller.act(recorded.obs[t], Targets(np.zeros((n, 3)), recorded.target_yaw[t], np.zeros(n, bool)))
        assert np.abs(action - recorded.actions[t]).max() <= TOLERANCE, t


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


@pytest.mark.parametrize("name", EXPORTABLE)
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
