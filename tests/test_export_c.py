"""C export: plain C99 that compiles warning-free with ``cc -std=c99 -O2 -Wall -Wextra -Werror``,
allocates nothing and includes only math.h; weights that read back bit for bit; byte-identical
files for the same input; parity with PyTorch (network) and with the Python cascade (network,
velocity PID and allocation, step by step) on 10 000 observations; and the same successes test
by test on 100 payload courses."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest
import torch

from quadrl.cli import main
from quadrl.controllers.base import Targets
from quadrl.controllers.learned import LearnedController
from quadrl.deploy import EXPORTABLE, export
from quadrl.deploy.c_export import CFLAGS, CController, CPolicy, compile_shared, to_c
from quadrl.deploy.parity import observation_set, record_flights, synthetic_observations
from quadrl.deploy.policy import ExportedPolicy, layers_of, read_policy
from quadrl.rl.sac import Actor
from quadrl.eval.protocol import EvaluationConfig, fly_batch

TOLERANCE = 1e-5
DT = 1.0 / 40.0


@pytest.fixture(scope="module")
def c_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("c")
    return {name: export(name, "c", folder / f"{name.replace('-', '_')}.c") for name in EXPORTABLE}


@pytest.fixture(scope="module")
def libraries(c_files, tmp_path_factory):
    folder = tmp_path_factory.mktemp("lib")
    return {name: compile_shared(source, folder / f"lib{source.stem}.so") for name, (source, _) in c_files.items()}


@pytest.fixture(scope="module")
def reference():
    return {name: LearnedController(name) for name in EXPORTABLE}


@pytest.fixture(scope="module")
def flights(reference):
    return {name: record_flights(reference[name], tests=16) for name in EXPORTABLE}


def test_compiles_as_strict_c99_without_allocation_or_other_headers(c_files, tmp_path):
    assert CFLAGS == ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror")
    for name, (source, header) in c_files.items():
        for flags in (CFLAGS, (*CFLAGS, "-pedantic-errors")):
            done = subprocess.run(["cc", *flags, "-c", str(source), "-o", str(tmp_path / "p.o")], capture_output=True, text=True)
            assert done.returncode == 0, done.stderr
        text = source.read_text() + header.read_text()
        includes = re.findall(r"#include\s*(\S+)", text)
        assert includes == ["<math.h>", f'"{header.name}"'], includes
        for word in ("malloc", "calloc", "realloc", "free("):
            assert word not in text, word  # no allocation
        assert not re.search(r"static\s+(?!const)\w+\s+\w+\s*[\[=;]", text)  # no mutable globals
        assert "void quadrl_policy_reset(quadrl_policy_state *s);" in header.read_text()
        assert "void quadrl_policy_act(quadrl_policy_state *s, const float obs[12], float action[4]);" in header.read_text()


def test_weights_read_back_bit_for_bit(c_files):
    for name, (source, _) in c_files.items():
        text = source.read_text()
        policy = read_policy(name)
        for k, layer in enumerate(policy.layers):
            for array, expected in ((f"W{k}", layer.weight.T), (f"B{k}", layer.bias)):
                body = re.search(rf"static const float {array}\[[^=]*= \{{(.*?)\n\}};", text, re.S).group(1)
                values = np.array([float(v) for v in re.findall(r"([-+0-9.eE]+)f", body)], dtype=np.float32)
                assert values.shape == (expected.size,)
                assert np.array_equal(values.view(np.uint32), np.ascontiguousarray(expected, np.float32).ravel().view(np.uint32))


def test_same_input_gives_byte_identical_files(c_files, tmp_path):
    for name in ("fully-learned", "cascade"):
        source, header = c_files[name]
        again_c, again_h = export(name, "c", tmp_path / source.name)
        assert again_c.read_bytes() == source.read_bytes() and again_h.read_bytes() == header.read_bytes()
    out = tmp_path / "cli" / "fixed_policy"
    assert main(["export", "--controller", "fixed", "--format", "c", "--out", str(out)]) == 0
    assert (tmp_path / "cli" / "fixed_policy.c").exists() and (tmp_path / "cli" / "fixed_policy.h").exists()
    assert '#include "fixed_policy.h"' in (tmp_path / "cli" / "fixed_policy.c").read_text()


def test_network_matches_pytorch_on_10000_observations(libraries, reference, flights):
    for name in EXPORTABLE:
        obs = observation_set(flights[name])
        with torch.no_grad():
            expected = reference[name].actor.deterministic(torch.as_tensor(obs)).numpy()
        got = CPolicy(libraries[name]).network(obs)
        assert np.abs(got - expected).max() <= TOLERANCE, name
        assert np.all(np.abs(got) <= 1.0)


def test_motor_policies_act_is_the_network(libraries, flights):
    for name in ("fully-learned", "fixed"):
        obs = observation_set(flights[name])[::5]
        policy = CPolicy(libraries[name])
        policy.reset(len(obs))
        assert np.array_equal(policy.act(obs), policy.network(obs))


def _python_cascade(reference: LearnedController, obs_steps: np.ndarray, yaw_steps: np.ndarray) -> np.ndarray:
    n = obs_steps.shape[1]
    reference.reset(n, DT)
    return np.stack([reference.act(o, Targets(np.zeros((n, 3)), y, np.zeros(n, bool))) for o, y in zip(obs_steps, yaw_steps)])


def test_c_cascade_matches_the_python_cascade_step_by_step(libraries, reference, flights):
    """The whole cascade in C (policy, velocity PID with its integrators and measured
    derivatives, tilt mapping, allocation, clipping) against LearnedController: the recorded
    flights replayed, and 6000 random and edge observations as 60 steps of 100 vehicles with
    random target yaws (the explicit input of quadrl_policy_act_target)."""
    policy = CPolicy(libraries["cascade"])
    assert policy.has_target
    recorded = flights["cascade"]
    n = recorded.obs.shape[1]
    policy.reset(n)
    got = np.stack([policy.act(o, y) for o, y in zip(recorded.obs, recorded.target_yaw)])
    assert np.abs(got - recorded.actions).max() <= TOLERANCE

    obs = synthetic_observations(6000, seed=3).reshape(60, 100, 12)
    yaw = np.random.default_rng(4).uniform(-np.pi, np.pi, (1, 100)).astype(np.float32).repeat(60, axis=0)
    expected = _python_cascade(reference["cascade"], obs, yaw.astype(np.float64))
    policy.reset(100)
    got = np.stack([policy.act(o, y) for o, y in zip(obs, yaw)])
    assert np.abs(got - expected).max() <= TOLERANCE
    # quadrl_policy_act is quadrl_policy_act_target with target yaw 0.
    policy.reset(100)
    zero = np.stack([policy.act(o, np.zeros(100)) for o in obs])
    policy.reset(100)
    assert np.array_equal(np.stack([policy.act(o) for o in obs]), zero)
    assert not np.array_equal(zero, got)  # the target yaw matters to the velocity PID


def test_results_do_not_depend_on_the_target_flags(c_files, libraries, flights, tmp_path):
    """fmaf rounds once on every target and nothing else is contracted, so a build for this CPU
    (hardware FMA, vector units) computes the same bits as the plain one."""
    source, _ = c_files["cascade"]
    native = CPolicy(compile_shared(source, tmp_path / "native.so", (*CFLAGS, "-march=native")))
    plain = CPolicy(libraries["cascade"])
    obs = observation_set(flights["cascade"]).reshape(100, 100, 12)
    assert np.array_equal(native.network(obs[0]), plain.network(obs[0]))
    native.reset(100)
    plain.reset(100)
    for o in obs:
        assert np.array_equal(native.act(o), plain.act(o))


@pytest.mark.parametrize("name", EXPORTABLE)
def test_closed_loop_same_successes_on_100_payload_courses(libraries, reference, name):
    config = EvaluationConfig(task="payload", successes=100, max_tests=100)
    expected, _ = fly_batch(reference[name], config, 0, 100)
    got, _ = fly_batch(CController(libraries[name], name), config, 0, 100)
    assert [r["success"] for r in got] == [r["success"] for r in expected]
    assert sum(r["success"] for r in expected) >= 50  # a controller that fails everything cannot match


def test_c_controller_refuses_another_control_rate_and_bad_observations(libraries):
    controller = CController(libraries["cascade"], "cascade")
    with pytest.raises(ValueError, match="40 Hz"):
        controller.reset(4, 0.05)
    controller.reset(4, DT)
    targets = Targets(np.zeros((4, 3)), np.zeros(4), np.ones(4, bool))
    obs = np.zeros((4, 12), np.float32)
    obs[2, 7] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        controller.act(obs, targets)
    with pytest.raises(ValueError, match="batch of 3"):
        controller.act(np.zeros((3, 12), np.float32), targets)
    assert controller.act(np.zeros((4, 12), np.float32), targets).shape == (4, 4)


def test_other_network_sizes_export_too(tmp_path):
    """The paper's 400-300 actor (SPEC 7), exported from an untrained network, on observations of
    flight size (for inputs of 1e3 PyTorch's own float32 result depends on how its kernel splits
    the 400- and 300-long sums: 2e-5 apart from onnxruntime there)."""
    torch.manual_seed(0)
    actor = Actor(12, 4, (400, 300))
    provenance = {"controller": "fully-learned", "policy_file": "none", "policy_sha256": "0" * 64, "commit": "test"}
    policy = ExportedPolicy("fully-learned", layers_of(actor), None, provenance)
    header, source = to_c(policy, "paper_size")
    (tmp_path / "paper_size.h").write_text(header)
    (tmp_path / "paper_size.c").write_text(source)
    lib = CPolicy(compile_shared(tmp_path / "paper_size.c", tmp_path / "libpaper.so"))
    obs = synthetic_observations(5000, seed=5)[:2000]  # the flight-range part
    with torch.no_grad():
        expected = actor.deterministic(torch.as_tensor(obs)).numpy()
    assert np.abs(lib.network(obs) - expected).max() <= TOLERANCE
