"""C export: plain C99 that compiles warning-free with ``cc -std=c99 -O2 -Wall -Wextra -Werror``,
allocates nothing and includes only math.h; weights that read back bit for bit; byte-identical
files for the same input; parity with PyTorch (network) and with the Python controllers step by
step (the position integral, network, and the cascade's velocity PID and allocation) on recorded
flights and 6000 random and edge observations; and the same successes test by test on 100
payload courses.

The default export flies what ``LearnedController(name)`` flies: the network with the position
integral in ``quadrl_policy_state``; its integral is the Python one bit for bit at every step and
its actions agree within TOLERANCE. ``-DQUADRL_POLICY_NO_INTEGRAL`` and ``export(...,
integral=False)`` fly the network alone, as ``LearnedController(name, integral=False)``."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest
import torch

from quadrl.cli import main
from quadrl.controllers.base import Targets
from quadrl.controllers.learned import PAPER_LEARNED, LearnedController
from quadrl.deploy import export
from quadrl.deploy.c_export import CFLAGS, CController, CPolicy, compile_shared, to_c
from quadrl.deploy.parity import observation_set, offset_sequences, record_flights, replay, synthetic_observations
from quadrl.deploy.policy import ExportedPolicy, layers_of, read_policy
from quadrl.eval.protocol import EvaluationConfig, fly_batch
from quadrl.policy.actor import Actor
from quadrl.policy.integral import (POSITION_INTEGRAL_GAIN, POSITION_INTEGRAL_LIMIT_M,
                                                  POSITION_INTEGRAL_RADIUS_M)

TOLERANCE = 1e-5
DT = 1.0 / 40.0
NO_INTEGRAL = "-DQUADRL_POLICY_NO_INTEGRAL"


@pytest.fixture(scope="module")
def c_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("c")
    return {name: export(name, "c", folder / f"{name.replace('-', '_')}.c") for name in PAPER_LEARNED}


@pytest.fixture(scope="module")
def libraries(c_files, tmp_path_factory):
    folder = tmp_path_factory.mktemp("lib")
    return {name: compile_shared(source, folder / f"lib{source.stem}.so") for name, (source, _) in c_files.items()}


@pytest.fixture(scope="module")
def plain_files(tmp_path_factory):
    """``integral=False``: the network alone."""
    folder = tmp_path_factory.mktemp("plain")
    return {name: export(name, "c", folder / f"{name.replace('-', '_')}_plain.c", integral=False) for name in PAPER_LEARNED}


@pytest.fixture(scope="module")
def plain_libraries(plain_files, tmp_path_factory):
    folder = tmp_path_factory.mktemp("plain_lib")
    return {name: compile_shared(source, folder / f"lib{source.stem}.so") for name, (source, _) in plain_files.items()}


@pytest.fixture(scope="module")
def reference():
    return {name: LearnedController(name) for name in PAPER_LEARNED}


@pytest.fixture(scope="module")
def flights(reference):
    return {name: record_flights(reference[name], tests=16) for name in PAPER_LEARNED}


def test_compiles_as_strict_c99_without_allocation_or_other_headers(c_files, plain_files, tmp_path):
    assert CFLAGS == ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror")
    for files, variants in ((c_files, ((), (NO_INTEGRAL,))), (plain_files, ((),))):
        for name, (source, header) in files.items():
            for extra in variants:
                for flags in (CFLAGS, (*CFLAGS, "-pedantic-errors")):
                    done = subprocess.run(["cc", *flags, *extra, "-c", str(source), "-o", str(tmp_path / "p.o")],
                                          capture_output=True, text=True)
                    assert done.returncode == 0, done.stderr
            text = source.read_text() + header.read_text()
            includes = re.findall(r"#include\s*(\S+)", text)
            assert includes == ["<math.h>", f'"{header.name}"'], includes
            for word in ("malloc", "calloc", "realloc", "free("):
                assert word not in text, word  # no allocation
            assert not re.search(r"static\s+(?!const)\w+\s+\w+\s*[\[=;]", text)  # no mutable globals
            assert "void quadrl_policy_reset(quadrl_policy_state *s);" in header.read_text()
            assert "void quadrl_policy_act(quadrl_policy_state *s, const float obs[12], float action[4]);" in header.read_text()
            assert "void quadrl_policy_network(const float obs[12], float out[4]);" in header.read_text()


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


def test_same_input_gives_byte_identical_files(c_files, plain_files, tmp_path):
    for name in ("fully-learned", "cascade"):
        for files, integral in ((c_files, True), (plain_files, False)):
            source, header = files[name]
            again_c, again_h = export(name, "c", tmp_path / source.name, integral=integral)
            assert again_c.read_bytes() == source.read_bytes() and again_h.read_bytes() == header.read_bytes()
    out = tmp_path / "cli" / "fixed_policy"
    assert main(["export", "--controller", "fixed", "--format", "c", "--out", str(out)]) == 0
    assert (tmp_path / "cli" / "fixed_policy.c").exists() and (tmp_path / "cli" / "fixed_policy.h").exists()
    assert '#include "fixed_policy.h"' in (tmp_path / "cli" / "fixed_policy.c").read_text()
    assert "double position_integral[3];" in (tmp_path / "cli" / "fixed_policy.h").read_text()  # the default


def test_the_header_documents_the_integral_with_the_python_constants(c_files, plain_files):
    for name, (source, header) in c_files.items():
        h, c = header.read_text(), source.read_text()
        assert "double position_integral[3];" in h
        assert "if |e| <= R:  I <- I + e * (K * dt);  then I <- clip(I, -L, L)" in h
        assert "replaced by (float)(e + I)" in h and NO_INTEGRAL in h
        assert (f"K = {POSITION_INTEGRAL_GAIN!r} 1/s, R = {POSITION_INTEGRAL_RADIUS_M!r} m, "
                f"L = {POSITION_INTEGRAL_LIMIT_M!r} m") in h
        assert ("(the velocity PID reads obs unshifted)" in h) == (name == "cascade")
        # The code's constants are the Python ones, bit for bit.
        for macro, value in (("GAIN", POSITION_INTEGRAL_GAIN), ("RADIUS_M", POSITION_INTEGRAL_RADIUS_M),
                             ("LIMIT_M", POSITION_INTEGRAL_LIMIT_M)):
            literal = re.search(rf"#define QUADRL_POLICY_POSITION_INTEGRAL_{macro} (\S+)", h).group(1)
            assert float(literal) == value, macro
        assert float(re.search(r"#define QUADRL_POLICY_DT_S (\S+)", h).group(1)) == DT
        assert "position_integral_input(s, obs, in);" in c
        provenance = read_policy(name).provenance
        constants = provenance["position_integral"]
        assert constants["enabled"] is True and provenance["control_rate_hz"] == 40.0
        assert (constants["gain_per_s"], constants["radius_m"], constants["limit_m"], constants["dt_s"]) == (
            POSITION_INTEGRAL_GAIN, POSITION_INTEGRAL_RADIUS_M, POSITION_INTEGRAL_LIMIT_M, DT)
        assert "I <- I + e * (K * dt)" in constants["rule"]
        assert '"position_integral": {' in h and '"enabled": true' in h
    for name, (source, header) in plain_files.items():  # the network alone: no trace of the integral
        text = source.read_text() + header.read_text()
        assert "position_integral" not in text and "POSITION_INTEGRAL" not in text
        assert "position_integral" not in read_policy(name, integral=False).provenance
        assert ("QUADRL_POLICY_DT_S" in text) == (name == "cascade")


def test_network_matches_pytorch_on_10000_observations(libraries, reference, flights):
    for name in PAPER_LEARNED:
        obs = observation_set(flights[name])
        with torch.no_grad():
            expected = reference[name].actor.deterministic(torch.as_tensor(obs)).numpy()
        got = CPolicy(libraries[name]).network(obs)
        assert np.abs(got - expected).max() <= TOLERANCE, name
        assert np.all(np.abs(got) <= 1.0)


def _replay(policy: CPolicy, obs_steps, yaw_steps=None):
    """Actions ``(T, N, 4)`` and integrals ``(T, N, 3)`` (None for a network-only export) of
    ``policy`` flown from a reset over the observations ``(T, N, 12)``."""
    policy.reset(obs_steps.shape[1])
    actions, integrals = [], []
    for t, obs in enumerate(obs_steps):
        actions.append(policy.act(obs, None if yaw_steps is None else yaw_steps[t]))
        if policy.carries_integral:
            integrals.append(policy.integral())
    return np.stack(actions), (np.stack(integrals) if integrals else None)


def _python(reference: LearnedController, obs_steps, yaw_steps=None):
    """Actions and integrals (None without) of the Python controller over the same steps."""
    return replay(reference, obs_steps, DT, yaw_steps, (lambda c: c.integral.value) if reference.use_integral else None)


def test_c_flies_as_the_learned_controller_step_by_step(libraries, reference, flights):
    """quadrl_policy_act (cascade: quadrl_policy_act_target) with the position integral in its state
    against LearnedController, step by step: (a) the recorded payload flights (16 courses each,
    the integral builds up near the waypoints), (b) offsets held inside and outside the radius
    until the integral saturates at its limit. The integral is the same bits at every step, the
    actions agree within TOLERANCE."""
    for name in PAPER_LEARNED:
        policy = CPolicy(libraries[name])
        assert policy.has_integral and policy.carries_integral and policy.dt_s == DT
        assert policy.has_target == (name == "cascade")
        recorded = flights[name]
        yaw = recorded.target_yaw if name == "cascade" else None
        got, integral = _replay(policy, recorded.obs, yaw)
        assert np.array_equal(integral, recorded.integral), name
        assert np.abs(got - recorded.actions).max() <= TOLERANCE, name
        assert np.abs(recorded.integral).max() > 0.01, name  # it did integrate

        offsets = offset_sequences()
        expected, expected_integral = _python(reference[name], offsets)
        got, integral = _replay(policy, offsets)
        assert np.array_equal(integral, expected_integral), name
        assert np.abs(got - expected).max() <= TOLERANCE, name
        assert np.abs(integral).max() == POSITION_INTEGRAL_LIMIT_M  # the clip was reached
        outside = np.all(np.linalg.norm(offsets[..., :3].astype(np.float64), axis=2) > POSITION_INTEGRAL_RADIUS_M, axis=0)
        assert outside.sum() >= 10 and np.all(integral[:, outside] == 0.0)  # never inside: nothing integrated


def test_c_cascade_matches_the_python_cascade_on_random_observations(libraries, reference):
    """The whole cascade in C (integral, policy, velocity PID with its integrators and measured
    derivatives, tilt mapping, allocation, clipping) against LearnedController on 6000 random and
    edge observations as 60 steps of 100 vehicles with random target yaws (the explicit input of
    quadrl_policy_act_target)."""
    policy = CPolicy(libraries["cascade"])
    obs = synthetic_observations(6000, seed=3).reshape(60, 100, 12)
    yaw = np.random.default_rng(4).uniform(-np.pi, np.pi, (1, 100)).astype(np.float32).repeat(60, axis=0)
    expected, expected_integral = _python(reference["cascade"], obs, yaw.astype(np.float64))
    got, integral = _replay(policy, obs, yaw)
    assert np.abs(got - expected).max() <= TOLERANCE
    assert np.array_equal(integral, expected_integral) and np.abs(integral).max() > 0.0
    # quadrl_policy_act is quadrl_policy_act_target with target yaw 0.
    zero, _ = _replay(policy, obs, np.zeros((60, 100)))
    assert np.array_equal(_replay(policy, obs)[0], zero)
    assert not np.array_equal(zero, got)  # the target yaw matters to the velocity PID


def test_without_the_integral_it_is_the_network_alone(c_files, libraries, plain_libraries, flights, tmp_path):
    """``export(..., integral=False)`` flies LearnedController(name, integral=False) (its own
    recorded flights, within TOLERANCE; a motor policy's act is its network, bit for bit), and
    the default file built with -DQUADRL_POLICY_NO_INTEGRAL computes the same bits as it, its
    integral staying 0."""
    for name in PAPER_LEARNED:
        plain = CPolicy(plain_libraries[name])
        assert not plain.has_integral and not plain.carries_integral
        own = record_flights(LearnedController(name, integral=False), tests=8)
        assert own.integral is None
        yaw = own.target_yaw if name == "cascade" else None
        got, _ = _replay(plain, own.obs, yaw)
        assert np.abs(got - own.actions).max() <= TOLERANCE, name
        if name != "cascade":
            obs = observation_set(flights[name])[::5]
            plain.reset(len(obs))
            assert np.array_equal(plain.act(obs), plain.network(obs))

        source, _ = c_files[name]
        built_library = compile_shared(source, tmp_path / f"no_integral_{source.stem}.so", (*CFLAGS, NO_INTEGRAL))
        built = CPolicy(built_library)
        assert built.carries_integral and not built.has_integral
        recorded = flights[name]  # flights where the integral mattered
        yaw = recorded.target_yaw if name == "cascade" else None
        got, integral = _replay(built, recorded.obs, yaw)
        assert np.array_equal(got, _replay(plain, recorded.obs, yaw)[0]), name
        assert np.all(integral == 0.0)
        assert not np.array_equal(got, _replay(CPolicy(libraries[name]), recorded.obs, yaw)[0])  # it matters
        if name != "cascade":
            CController(built_library).reset(4, 0.01)  # the network alone has no control period


def test_results_do_not_depend_on_the_target_flags(c_files, libraries, flights, tmp_path):
    """fmaf rounds once on every target and nothing else is contracted, so a build for this CPU
    (hardware FMA, vector units) computes the same bits as the plain one, integral included."""
    for name in ("fully-learned", "cascade"):
        source, _ = c_files[name]
        native = CPolicy(compile_shared(source, tmp_path / f"native_{source.stem}.so", (*CFLAGS, "-march=native")))
        plain = CPolicy(libraries[name])
        obs = observation_set(flights[name]).reshape(100, 100, 12)
        assert np.array_equal(native.network(obs[0]), plain.network(obs[0]))
        for steps in (obs, offset_sequences(steps=200)):
            a, ia = _replay(native, steps)
            b, ib = _replay(plain, steps)
            assert np.array_equal(a, b) and np.array_equal(ia, ib), name


@pytest.mark.parametrize("name", PAPER_LEARNED)
def test_closed_loop_same_successes_on_100_payload_courses(libraries, reference, name):
    config = EvaluationConfig(task="payload", successes=100, max_tests=100)
    expected, _ = fly_batch(reference[name], config, 0, 100)
    got, _ = fly_batch(CController(libraries[name], name), config, 0, 100)
    assert [r["success"] for r in got] == [r["success"] for r in expected]
    assert sum(r["success"] for r in expected) >= 50  # a controller that fails everything cannot match


def test_c_controller_refuses_another_control_rate_and_bad_observations(libraries, plain_libraries):
    for name in ("cascade", "fully-learned"):  # the velocity PID, the position integral
        controller = CController(libraries[name], name)
        with pytest.raises(ValueError, match="40 Hz"):
            controller.reset(4, 0.05)
    CController(plain_libraries["fully-learned"]).reset(4, 0.05)  # the network alone has no period
    controller = CController(libraries["cascade"], "cascade")
    controller.reset(4, DT)
    targets = Targets(np.zeros((4, 3)), np.zeros(4), np.ones(4, bool))
    obs = np.zeros((4, 12), np.float32)
    obs[2, 7] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        controller.act(obs, targets)
    with pytest.raises(ValueError, match="batch of 3"):
        controller.act(np.zeros((3, 12), np.float32), targets)
    assert controller.act(np.zeros((4, 12), np.float32), targets).shape == (4, 4)


def test_the_integral_steps_at_the_compiled_period(c_files, tmp_path):
    """-DQUADRL_POLICY_DT_S sets another control period; CController checks it, and the integral
    is then the one LearnedController keeps at that dt, bit for bit."""
    source, _ = c_files["fully-learned"]
    library = compile_shared(source, tmp_path / "lib100hz.so", (*CFLAGS, "-DQUADRL_POLICY_DT_S=0.01"))
    fast = CPolicy(library)
    assert fast.dt_s == 0.01
    CController(library).reset(4, 0.01)
    with pytest.raises(ValueError, match="100 Hz"):
        CController(library).reset(4, DT)
    steps = offset_sequences(steps=200, n=16, seed=1)
    reference = LearnedController("fully-learned")
    reference.reset(16, 0.01)
    fast.reset(16)
    targets = Targets(np.zeros((16, 3)), np.zeros(16), np.zeros(16, bool))
    for obs in steps:
        assert np.abs(fast.act(obs) - reference.act(obs, targets)).max() <= TOLERANCE
        assert np.array_equal(fast.integral(), reference.integral.value)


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
