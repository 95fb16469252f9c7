"""``--policy PATH`` and ``--gains PATH`` on ``quadrl evaluate``, ``render`` and ``stress``: the
file given is what flies, and a missing, empty or foreign file, or an option the controller
has no use for, gets one line before any work."""

from __future__ import annotations

import json

import pytest
import torch

from quadrl import cli
from quadrl.controllers.learned import shipped_policy_path
from quadrl.eval import stress as stress_module
from quadrl.eval.stress import Job, StressConfig, jobs_for, load_controller
from quadrl.policy.actor import Actor
from quadrl.policy.file import save_policy

from test_cli import assert_one_line_error, run

GAINS_DIR = shipped_policy_path("fixed").parent.parent / "gains"


def _policy(path, controller="fully-learned", seed=5):
    torch.manual_seed(seed)
    actor = Actor(12, 4, (16, 16))
    save_policy(path, actor, {"controller": controller, "hidden": [16, 16]})
    return path, actor


# Modules that bind the protocol's functions by name at import: imported now, before any test
# below replaces those functions, so that they keep the real ones for the rest of the session.
import quadrl.deploy.parity  # noqa: E402,F401
import quadrl.report.experiments  # noqa: E402,F401
import quadrl.report.robustness  # noqa: E402,F401
import quadrl.rl.runs  # noqa: E402,F401  (binds quadrl.rl.train.train, replaced in test_train_device)


class _Stop(Exception):
    """Raised by the stand-in for the work, after it saw the controller."""


@pytest.fixture
def flown(monkeypatch):
    """The controller the command would fly (the work itself is replaced)."""
    seen = {}

    def capture(controller, *args, **kwargs):
        seen["controller"] = controller
        raise _Stop

    import quadrl.eval.protocol as protocol
    import quadrl.eval.render as render

    monkeypatch.setattr(protocol, "evaluate", capture)
    monkeypatch.setattr(render, "render_flight", capture)
    return seen


def _fly(argv, tmp_path, flown):
    with pytest.raises(_Stop):
        cli.main([*argv, "--out", str(tmp_path / ("flight.gif" if argv[0] == "render" else "out"))])
    return flown["controller"]


@pytest.mark.parametrize("command", ["evaluate", "render"])
def test_policy_is_the_actor_that_flies(command, tmp_path, flown):
    path, actor = _policy(tmp_path / "mine.safetensors")
    controller = _fly([command, "--controller", "fully-learned", "--task", "waypoint", "--policy", str(path)], tmp_path, flown)
    for a, b in zip(controller.actor.state_dict().values(), actor.state_dict().values()):
        assert torch.equal(a, b)
    shipped = _fly([command, "--controller", "fully-learned", "--task", "waypoint"], tmp_path, flown)
    assert shipped.actor.mean.weight.shape != actor.mean.weight.shape or not torch.equal(shipped.actor.mean.weight, actor.mean.weight)


@pytest.mark.parametrize("command", ["evaluate", "render"])
def test_gains_are_the_gains_that_fly(command, tmp_path, flown):
    from quadrl.controllers.pose_pid import PosePID, VelocityPID

    mine = json.loads((GAINS_DIR / "paper-pose.json").read_text())
    mine["gains"] = {k: v * 0.9 for k, v in mine["gains"].items()}
    (tmp_path / "mine.json").write_text(json.dumps(mine))
    pid = _fly([command, "--controller", "pose-pid", "--task", "payload", "--gains", str(tmp_path / "mine.json")], tmp_path, flown)
    assert pid.gains.to_dict()["gains"] == pytest.approx(mine["gains"])
    assert pid.gains.to_dict() != PosePID().gains.to_dict()
    # The cascade: its velocity PID flies the gains given, not those its policy was trained with.
    cascade = _fly([command, "--controller", "cascade", "--task", "payload", "--gains", "paper-velocity"], tmp_path, flown)
    assert cascade.pid.gains.to_dict() == VelocityPID("paper-velocity").gains.to_dict()
    assert cascade.pid.gains.to_dict() != VelocityPID().gains.to_dict()


def _bad_files(tmp_path):
    (tmp_path / "empty.safetensors").write_bytes(b"")
    (tmp_path / "gains.json").write_text((GAINS_DIR / "paper-pose.json").read_text())
    _policy(tmp_path / "fixed.safetensors", controller="fixed")
    (tmp_path / "empty.json").write_text("")
    return [
        (["--controller", "fully-learned", "--policy", str(tmp_path / "missing.safetensors")], "--policy: policy file", "does not exist"),
        (["--controller", "fully-learned", "--policy", str(tmp_path / "empty.safetensors")], "--policy: policy file", "is empty"),
        (["--controller", "fully-learned", "--policy", str(tmp_path / "gains.json")], "--policy: policy file", "gains.json"),
        (["--controller", "fully-learned", "--policy", str(tmp_path / "fixed.safetensors")], "--policy", "holds a 'fixed' policy"),
        (["--controller", "fully-learned", "--policy", ""], "--policy = '' is empty", ""),
        (["--controller", "pose-pid", "--policy", str(tmp_path / "fixed.safetensors")], "--policy is for the learned controllers", "a PID takes --gains"),
        (["--controller", "hover", "--policy", str(tmp_path / "fixed.safetensors")], "--policy is for the learned controllers", "'hover'"),
        (["--controller", "fully-learned", "--gains", "paper-pose"], "--gains is for the PIDs", "a learned controller takes --policy"),
        (["--controller", "fixed", "--gains", "paper-velocity"], "--gains is for the PIDs", "'fixed'"),
        (["--controller", "hover", "--gains", "paper-pose"], "--gains is for the PIDs", "'hover'"),
        (["--controller", "pose-pid", "--gains", str(tmp_path / "missing.json")], "--gains:", "missing.json"),
        (["--controller", "pose-pid", "--gains", str(tmp_path / "empty.json")], "--gains: gains file", "is empty"),
        (["--controller", "pose-pid", "--gains", "paper-velocity"], "--gains:", "cannot drive"),
        (["--controller", "cascade", "--gains", "paper-pose"], "--gains:", "cannot drive"),
        (["--controller", "pose-pid", "--gains", str(tmp_path / "fixed.safetensors")], "--gains: gains file", "fixed.safetensors"),
    ]


@pytest.mark.parametrize("command", ["evaluate", "render"])
def test_bad_policy_and_gains_get_one_line_before_any_work(command, tmp_path, flown, capsys):
    out = tmp_path / "out"
    for options, first, second in _bad_files(tmp_path):
        argv = [command, "--task", "payload", *options, "--out", str(out / ("f.gif" if command == "render" else "o"))]
        last = assert_one_line_error(*run(argv, capsys), command=command)
        assert first in last and second in last, (options, last)
        assert "controller" not in flown, "the work started"
        assert not out.exists(), "a refused command wrote something"


# ------------------------------------------------------------------------------------- stress
def test_stress_gives_the_file_to_its_one_controller(tmp_path):
    path, _ = _policy(tmp_path / "mine.safetensors")
    config = StressConfig(controllers=("fully-learned", "pose-pid"), axes=("latency",), policy=str(path), gains="paper-pose")
    jobs = {j.controller: j for j in jobs_for(config)}
    assert (jobs["fully-learned"].policy, jobs["fully-learned"].gains) == (str(path), None)
    assert (jobs["pose-pid"].policy, jobs["pose-pid"].gains) == (None, "paper-pose")
    plain = StressConfig(controllers=("fully-learned", "pose-pid"), axes=("latency",))
    assert all(j.policy is None and j.gains is None for j in jobs_for(plain))
    assert StressConfig(controllers=("cascade", "fixed"), gains="paper-velocity").file_targets() == {"cascade": {"gains": "paper-velocity"}}


def test_stress_job_key_covers_the_file_and_its_bytes(tmp_path):
    path, _ = _policy(tmp_path / "mine.safetensors")
    base = Job("fully-learned", "latency", (0,), 2, "payload-experiment", None, 0)
    mine = Job("fully-learned", "latency", (0,), 2, "payload-experiment", None, 0, policy=str(path))
    # A job without files keeps the identity of the jobs written before these options; its key
    # covers the shipped policy's bytes (a re-shipped policy is flown again).
    from dataclasses import asdict
    import hashlib

    from quadrl.controllers.learned import shipped_policy_path

    old = {k: v for k, v in asdict(base).items() if k not in ("policy", "gains")}
    assert base.identity() == old
    shipped = [hashlib.sha256(shipped_policy_path("fully-learned").read_bytes()).hexdigest()]
    assert base.key == hashlib.sha256(json.dumps({**old, "shipped_sha256": shipped}, sort_keys=True).encode()).hexdigest()[:16]
    key = mine.key
    assert key != base.key
    assert Job("fully-learned", "latency", (0,), 2, "payload-experiment", None, 0, gains="paper-velocity").key not in (key, base.key)
    _policy(path, seed=6)  # the same path, other weights: the finished job no longer fits
    assert mine.key != key
    record = {"job": mine.identity(), "key": mine.key, "counts": [{"tests": 2}]}
    (tmp_path / "job.json").write_text(json.dumps(record))
    assert stress_module.load_job(tmp_path / "job.json", mine) is not None
    assert stress_module.load_job(tmp_path / "job.json", base) is None


def test_stress_job_flies_its_policy(tmp_path, monkeypatch):
    path, actor = _policy(tmp_path / "mine.safetensors")
    seen = {}

    def capture(controller, *args, **kwargs):
        seen["controller"] = controller
        raise _Stop

    import quadrl.eval.protocol as protocol

    monkeypatch.setattr(protocol, "fly_batch", capture)
    with pytest.raises(_Stop):
        stress_module.run_job(Job("fully-learned", "latency", (0,), 1, "payload-experiment", None, 0, policy=str(path)))
    assert torch.equal(seen["controller"].actor.mean.weight, actor.mean.weight)
    with pytest.raises(_Stop):
        stress_module.run_job(Job("cascade", "latency", (0,), 1, "payload-experiment", None, 0, gains="paper-velocity"))
    assert seen["controller"].pid.gains.to_dict() == load_controller("velocity-pid", gains="paper-velocity").gains.to_dict()


def test_stress_refuses_an_option_without_exactly_one_controller(tmp_path, capsys):
    path, _ = _policy(tmp_path / "mine.safetensors")
    out = tmp_path / "out"
    cases = [
        ([], "--policy", str(path), "have 4: choose one with --controllers"),  # the default set: four learned, adaptive among them
        (["--controllers", "pose-pid"], "--policy", str(path), "have 0"),
        (["--controllers", "fully-learned", "fixed"], "--policy", str(path), "have 2"),
        (["--controllers", "pose-pid", "cascade"], "--gains", "paper-pose", "have 2"),
        (["--controllers", "fully-learned"], "--gains", "paper-pose", "have 0"),
        (["--controllers", "fixed"], "--policy", str(path), "holds a 'fully-learned' policy, not a 'fixed' one"),
        (["--controllers", "fixed", "pose-pid"], "--gains", str(tmp_path / "nope.json"), "nope.json"),
        (["--controllers", "fixed"], "--policy", str(tmp_path / "nope.safetensors"), "does not exist"),
    ]
    for controllers, option, value, fragment in cases:
        last = assert_one_line_error(*run(["stress", *controllers, option, value, "--out", str(out)], capsys), "stress")
        assert fragment in last, last
        assert not out.exists()


# -------------------------------------------------------------------------------- train --device
def test_train_device(tmp_path, monkeypatch, capsys):
    if not torch.cuda.is_available():
        last = assert_one_line_error(*run(["train", "--controller", "fixed", "--device", "cuda", "--out", str(tmp_path / "o")], capsys), "train")
        assert last.endswith("--device cuda: no CUDA GPU is available to this torch (" + torch.__version__ + "); use --device cpu")
        assert not (tmp_path / "o").exists()
    code, err = run(["train", "--controller", "fixed", "--device", "tpu"], capsys)
    assert code == 2 and "invalid choice: 'tpu'" in err
    import quadrl.rl.train as train_module

    seen = []

    def fake_train(config, out, **kwargs):
        seen.append(kwargs["device"])
        raise _Stop

    monkeypatch.setattr(train_module, "train", fake_train)
    for argv, device in ((["--device", "cpu"], "cpu"), ([], None)):
        with pytest.raises(_Stop):
            cli.main(["train", "--controller", "fixed", *argv, "--out", str(tmp_path / "t")])
        assert seen[-1] == device
