"""Nothing loaded from a file runs code, and a damaged file is refused with one line naming it:
policies (safetensors; legacy ``.pt`` only through ``torch.load(weights_only=True)``), training
and tuning checkpoints (a SHA-256 verified before parsing; the tuner resumes by replaying
pycma), and the job files ``reproduce --resume`` would reuse."""

import csv
import io
import json
import os
import pickle
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from quadrl import controllers
from quadrl.controllers.learned import LEARNED, LearnedController, load_actor, shipped_policy_path
from quadrl.io import atomic_write_checked, read_checked
from quadrl.policy import file as policy_file
from quadrl.policy.actor import Actor
from quadrl.policy.file import load_policy, save_policy
from quadrl.rl.sac import SACConfig
from quadrl.rl.train import CHECKPOINT, POLICY, TrainConfig, load_checkpoint, train


def _one_line(err: pytest.ExceptionInfo, *fragments: str) -> str:
    message = str(err.value)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    return message


class RunsCode:
    """Unpickling this creates the marker file: what a crafted file would do."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


# ------------------------------------------------------------------------------- policies
@pytest.mark.parametrize("name", LEARNED)
def test_shipped_policies_are_safetensors_with_their_metadata(name):
    path = shipped_policy_path(name)
    assert path.suffix == ".safetensors" and path.exists()
    assert not path.with_suffix(".pt").exists()
    state, meta = load_policy(path, name)
    assert meta["format"] == "quadrl-policy" and meta["controller"] == name and meta["hidden"] == [256, 256]
    assert all(t.dtype == torch.float32 for t in state.values())
    if name == "cascade":
        assert meta["velocity_gains"]["controller"] == "velocity-pid"
    assert path.with_suffix(".json").exists()  # the provenance beside it


def test_save_policy_round_trips_and_is_reproducible(tmp_path):
    actor, meta = load_actor(shipped_policy_path("cascade"))
    keep = {k: v for k, v in meta.items() if k not in ("format", "version")}
    save_policy(tmp_path / "a.safetensors", actor, keep)
    save_policy(tmp_path / "b.safetensors", actor, keep)
    assert (tmp_path / "a.safetensors").read_bytes() == (tmp_path / "b.safetensors").read_bytes()
    assert (tmp_path / "a.safetensors").read_bytes() == shipped_policy_path("cascade").read_bytes()
    again, meta2 = load_actor(tmp_path / "a.safetensors", "cascade")
    assert meta2 == meta
    for (k, a), (_, b) in zip(actor.state_dict().items(), again.state_dict().items()):
        assert torch.equal(a.view(torch.int32), b.view(torch.int32)), k


@pytest.mark.parametrize("as_path", [str, Path])
def test_load_takes_str_and_path(as_path, tmp_path):
    target = tmp_path / "mine.safetensors"
    shutil.copyfile(shipped_policy_path("fixed"), target)
    controller = controllers.load("fixed", policy=as_path(target))
    assert controller.metadata["controller"] == "fixed"


def _foreign_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    """Bad policy files and a fragment of the error each must give."""
    shipped = shipped_policy_path("fully-learned").read_bytes()
    files = {}

    def put(name: str, data: bytes, fragment: str):
        path = tmp / name
        path.write_bytes(data)
        files[name] = (path, fragment)

    put("empty.safetensors", b"", "is empty")
    put("truncated.safetensors", shipped[: len(shipped) // 2], "truncated")
    put("header-only.safetensors", shipped[:40], "truncated")
    put("random.safetensors", np.random.default_rng(0).bytes(5000), "not a safetensors file")
    put("text.safetensors", b"hello, I am not a policy\n" * 10, "not a safetensors file")
    (tmp / "folder.safetensors").mkdir()
    files["folder.safetensors"] = (tmp / "folder.safetensors", "is a directory")
    files["missing.safetensors"] = (tmp / "missing.safetensors", "does not exist")

    save_file({"w": torch.zeros(3)}, tmp / "other-program.safetensors", metadata={"author": "someone"})
    files["other-program.safetensors"] = (tmp / "other-program.safetensors", "without quadrl metadata")
    meta = {"format": "quadrl-policy", "version": 1, "controller": "fully-learned", "hidden": [256, 256], "obs_dim": 12, "act_dim": 4}
    save_file({"w": torch.zeros(3)}, tmp / "names.safetensors", metadata={"quadrl": json.dumps(meta)})
    files["names.safetensors"] = (tmp / "names.safetensors", "missing tensors")
    small = Actor(12, 4, (32, 32))
    save_file(dict(small.state_dict()), tmp / "shapes.safetensors", metadata={"quadrl": json.dumps(meta)})
    files["shapes.safetensors"] = (tmp / "shapes.safetensors", "an actor of hidden sizes [256, 256] has float32 [256, 12]")
    big = Actor(12, 4, (256, 256))
    save_file({k: v.double() for k, v in big.state_dict().items()}, tmp / "float64.safetensors", metadata={"quadrl": json.dumps(meta)})
    files["float64.safetensors"] = (tmp / "float64.safetensors", "torch.float64")
    state = dict(big.state_dict())
    state["mean.bias"] = torch.full((4,), float("nan"))
    save_file(state, tmp / "nan.safetensors", metadata={"quadrl": json.dumps(meta)})
    files["nan.safetensors"] = (tmp / "nan.safetensors", "non-finite")
    save_file(dict(big.state_dict()), tmp / "no-controller.safetensors", metadata={"quadrl": json.dumps({**meta, "controller": "lqr"})})
    files["no-controller.safetensors"] = (tmp / "no-controller.safetensors", "names controller 'lqr'")
    save_file(dict(big.state_dict()), tmp / "hidden.safetensors", metadata={"quadrl": json.dumps({**meta, "hidden": "big"})})
    files["hidden.safetensors"] = (tmp / "hidden.safetensors", "hidden = 'big'")
    save_file(dict(big.state_dict()), tmp / "not-json.safetensors", metadata={"quadrl": "{not json"})
    files["not-json.safetensors"] = (tmp / "not-json.safetensors", "not JSON")
    buf = io.BytesIO()
    torch.save({"weights": torch.zeros(3)}, buf)
    put("foreign-dict.pt", buf.getvalue(), "not a quadrl policy")
    return files


def test_every_bad_policy_file_gets_one_line(tmp_path):
    for name, (path, fragment) in _foreign_files(tmp_path).items():
        with pytest.raises(ValueError) as err:
            controllers.load("fully-learned", policy=path)
        _one_line(err, str(path), fragment)
        with pytest.raises(ValueError) as err:
            load_actor(str(path))
        _one_line(err, str(path), fragment)


def test_a_policy_of_another_controller_is_refused_naming_both(tmp_path):
    with pytest.raises(ValueError) as err:
        controllers.load("fully-learned", policy=shipped_policy_path("cascade"))
    _one_line(err, "'cascade' policy, not a 'fully-learned' one", str(shipped_policy_path("cascade")))
    with pytest.raises(ValueError) as err:
        LearnedController("cascade", shipped_policy_path("fixed"))
    _one_line(err, "'fixed' policy, not a 'cascade' one")


def test_a_cascade_policy_with_bad_velocity_gains_names_the_file(tmp_path):
    actor, meta = load_actor(shipped_policy_path("cascade"))
    gains = dict(meta["velocity_gains"], gains={**meta["velocity_gains"]["gains"], "kp_xy": "abc"})
    bad = tmp_path / "bad-gains.safetensors"
    save_policy(bad, actor, {**{k: v for k, v in meta.items() if k not in ("format", "version")}, "velocity_gains": gains})
    with pytest.raises(ValueError) as err:
        controllers.load("cascade", policy=bad)
    _one_line(err, f"policy file {bad}: velocity_gains", "kp_xy")


@pytest.mark.parametrize("policy,fragment", [("", "is empty"), (3, "must be a file path"), (True, "must be a file path"), (["a"], "must be a file path")])
def test_a_policy_that_is_no_path(policy, fragment):
    with pytest.raises(ValueError) as err:
        controllers.load("fully-learned", policy=policy)
    _one_line(err, fragment)


def test_a_legacy_pt_policy_loads_only_through_weights_only_and_converts(tmp_path):
    actor, meta = load_actor(shipped_policy_path("fully-learned"))
    legacy = tmp_path / "old.pt"
    torch.save({"actor": actor.state_dict(), "hidden": [256, 256], "controller": "fully-learned", "preset": "fast", "seed": 0,
                "episodes": 1200, "wall_time_s": 1.0}, legacy)
    with pytest.warns(UserWarning, match="legacy .pt policy"):
        old = LearnedController("fully-learned", legacy)
    obs = np.random.default_rng(0).normal(size=(130, 12))
    new = LearnedController("fully-learned")
    old.reset(130, 0.025)
    new.reset(130, 0.025)
    np.testing.assert_array_equal(old.act(obs, None), new.act(obs, None))
    assert policy_file.main([str(legacy), str(tmp_path / "new.safetensors")]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the converted file is no legacy file
        converted = LearnedController("fully-learned", tmp_path / "new.safetensors")
    converted.reset(130, 0.025)
    np.testing.assert_array_equal(converted.act(obs, None), new.act(obs, None))


def test_the_legacy_conversion_runs_as_the_module_its_messages_name(tmp_path):
    """``python -m quadrl.policy.file OLD.pt NEW.safetensors``, the command a legacy file's
    warning names, converts it to the policy the in-process conversion writes."""
    actor, _ = load_actor(shipped_policy_path("fixed"))
    legacy = tmp_path / "old.pt"
    torch.save({"actor": actor.state_dict(), "hidden": [256, 256], "controller": "fixed", "preset": "fast", "seed": 0,
                "episodes": 1200, "wall_time_s": 1.0}, legacy)
    with pytest.warns(UserWarning, match=r"python -m quadrl\.policy\.file "):
        load_policy(legacy)
    done = subprocess.run([sys.executable, "-m", "quadrl.policy.file", str(legacy), str(tmp_path / "cli.safetensors")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert policy_file.main([str(legacy), str(tmp_path / "here.safetensors")]) == 0
    assert (tmp_path / "cli.safetensors").read_bytes() == (tmp_path / "here.safetensors").read_bytes()


@pytest.mark.parametrize("container", ["pickle", "torch-zip"])
def test_a_crafted_pt_policy_runs_no_code(tmp_path, container):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    if container == "pickle":
        evil.write_bytes(pickle.dumps({"actor": RunsCode(marker), "hidden": [256, 256]}, protocol=2))
    else:
        torch.save({"actor": RunsCode(marker), "hidden": [256, 256]}, evil)
    with pytest.raises(ValueError) as err:
        controllers.load("fully-learned", policy=evil)
    _one_line(err, str(evil), "weights_only=True", "never unpickles code")
    assert not marker.exists()


# ------------------------------------------------------------------------------- training checkpoints
TINY = SACConfig(preset="test", episodes=12, num_envs=4, hidden=(32, 32), buffer_size=20_000, initial_random_steps=200,
                 batch_size=64, gradient_steps_per_episode=8, actor_lr=3e-4)


@pytest.fixture(scope="module")
def interrupted_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    config = TrainConfig("fully-learned", TINY, seed=4, test_every=100, checkpoint_every=2)
    train(config, out, progress=False, stop_after_episodes=4)
    return out, config


def _damaged(data: bytes, how: str) -> bytes:
    if how == "empty":
        return b""
    if how == "truncated":
        return data[: len(data) * 2 // 3]
    if how == "random":
        return np.random.default_rng(1).bytes(len(data))
    if how == "flipped":
        middle = len(data) // 2
        return data[:middle] + bytes([data[middle] ^ 0x01]) + data[middle + 1 :]
    if how == "header-only":
        return data[: data.index(b"\n") + 1]
    raise AssertionError(how)


@pytest.mark.parametrize("how,fragment", [("empty", "is empty"), ("truncated", "truncated"), ("random", "not a training checkpoint"),
                                          ("flipped", "SHA-256"), ("header-only", "truncated")])
def test_a_damaged_training_checkpoint_is_refused_in_one_line(interrupted_run, tmp_path, how, fragment):
    source, config = interrupted_run
    out = tmp_path / "run"
    shutil.copytree(source, out)
    (out / CHECKPOINT).write_bytes(_damaged((source / CHECKPOINT).read_bytes(), how))
    with pytest.raises(ValueError) as err:
        train(config, out, resume=True, progress=False)
    _one_line(err, str(out / CHECKPOINT), fragment, "without --resume")


def test_train_resume_on_a_damaged_checkpoint_from_the_cli(interrupted_run, tmp_path, capsys):
    from quadrl.cli import main

    out = tmp_path / "run"
    out.mkdir()
    (out / CHECKPOINT).write_bytes(b"\x00garbage")
    assert main(["train", "--controller", "fully-learned", "--episodes", "2", "--out", str(out), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out / CHECKPOINT) in err and "Traceback" not in err


def test_a_checkpoint_with_a_valid_checksum_still_runs_no_code(tmp_path):
    marker = tmp_path / "pwned"
    buf = io.BytesIO()
    torch.save({"config": RunsCode(marker)}, buf)
    atomic_write_checked(tmp_path / CHECKPOINT, "training-checkpoint", buf.getvalue())
    with pytest.raises(ValueError) as err:
        load_checkpoint(tmp_path / CHECKPOINT)
    _one_line(err, str(tmp_path / CHECKPOINT), "cannot read")
    assert not marker.exists()


def test_a_legacy_pickled_checkpoint_is_not_read(tmp_path):
    marker = tmp_path / "pwned"
    (tmp_path / "checkpoint.pt").write_bytes(pickle.dumps(RunsCode(marker)))
    with pytest.raises(ValueError) as err:
        train(TrainConfig("fully-learned", TINY), tmp_path, resume=True, progress=False)
    _one_line(err, "older quadrl", "not read")
    assert not marker.exists()


def test_checkpoint_holds_only_plain_data_and_the_finished_policy_is_safetensors(interrupted_run, tmp_path):
    source, config = interrupted_run
    payload = read_checked(source / CHECKPOINT, "training-checkpoint", "")
    torch.load(io.BytesIO(payload), weights_only=True)  # no allow-list needed: tensors and containers only
    state, saved = load_checkpoint(source / CHECKPOINT)
    assert saved == config and state.episodes >= 4
    # a buffer of 20 000 slots holding a few thousand transitions: the file holds those only
    assert (source / CHECKPOINT).stat().st_size < 2_000_000


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("done")
    train(TrainConfig("fully-learned", TINY, seed=4, test_every=100, checkpoint_every=100), out, progress=False)
    return out


def test_a_finished_run_writes_a_safetensors_policy(finished_run):
    _, meta = load_policy(finished_run / POLICY, "fully-learned")
    assert meta["hidden"] == [32, 32] and meta["seed"] == 4 and meta["episodes"] >= 12 and meta["preset"] == "test"
    assert not list(finished_run.glob("*.pt"))


def test_ship_copies_the_checked_policy(finished_run, tmp_path, monkeypatch):
    from quadrl.pipeline import ship as export

    monkeypatch.setattr(export, "shipped_policy_path", lambda name: tmp_path / f"{name}.safetensors")
    target = export.ship(finished_run, "fully-learned", command="quadrl train --controller fully-learned")
    assert target == tmp_path / "fully-learned.safetensors"
    assert target.read_bytes() == (finished_run / POLICY).read_bytes()
    provenance = json.loads(target.with_suffix(".json").read_text())
    assert provenance["controller"] == "fully-learned" and provenance["seed"] == 4 and provenance["episodes"] >= 12
    assert target.with_suffix(".metrics.csv").exists() and target.with_suffix(".runs.csv").exists()
    # a selection that lists its run folders (one of them without its policy): their curves
    selection = {"policies": [str(finished_run / POLICY), None], "runs": [str(finished_run), str(finished_run)]}
    export.ship(finished_run, "fully-learned", command="x", selection=selection)
    with open(target.with_suffix(".runs.csv"), newline="") as f:
        runs = [row["run"] for row in csv.DictReader(f)]
    assert sorted(set(runs)) == ["0", "1"] and runs.count("0") == runs.count("1") > 0
    assert json.loads(target.with_suffix(".json").read_text())["runs"] == 2
    # without the runs list (quadrl train --runs): the kept policies' folders, a None one skipped
    export.ship(finished_run, "fully-learned", command="x", selection={"policies": [None, str(finished_run / POLICY)]})
    assert json.loads(target.with_suffix(".json").read_text())["runs"] == 1
    with pytest.raises(ValueError) as err:
        export.ship(finished_run, "cascade", command="x")
    _one_line(err, "'fully-learned' policy, not a 'cascade' one")
    assert not (tmp_path / "cascade.safetensors").exists()


def test_reselect_keeps_the_shipped_policy_and_records_the_new_runs(finished_run, tmp_path, monkeypatch):
    """Runs added later chose the shipped policy again: the policy and its training provenance
    stay, the selection and every run's curve are the new ones; another choice is refused."""
    from quadrl.pipeline import ship as export

    monkeypatch.setattr(export, "shipped_policy_path", lambda name: tmp_path / f"{name}.safetensors")
    target = export.ship(finished_run, "fully-learned", command="quadrl train --controller fully-learned --runs 1")
    before = json.loads(target.with_suffix(".json").read_text())
    selection = {"controller": "fully-learned", "policies": [None, str(finished_run / POLICY)], "selected": 1,
                 "selected_policy": str(finished_run / POLICY), "runs": [str(finished_run), str(finished_run)]}
    export.reselect("fully-learned", selection, "python -m quadrl.pipeline.selection fully-learned A B --out S")
    after = json.loads(target.with_suffix(".json").read_text())
    assert target.read_bytes() == (finished_run / POLICY).read_bytes()
    assert after["runs"] == 2 and after["selection"] == selection and after["selection_command"].startswith("python -m")
    assert {k: v for k, v in after.items() if k not in ("runs", "selection", "selection_command")} == \
        {k: v for k, v in before.items() if k not in ("runs", "selection")}
    with open(target.with_suffix(".runs.csv"), newline="") as f:
        assert sorted({row["run"] for row in csv.DictReader(f)}) == ["0", "1"]
    other = tmp_path / "other.safetensors"
    other.write_bytes(b"not the shipped one")
    for bad, message in (({**selection, "selected_policy": str(other)}, "not the shipped 'fully-learned' policy"),
                         ({**selection, "controller": "cascade"}, "of 'cascade' runs, not 'fully-learned' ones")):
        with pytest.raises(ValueError) as err:
            export.reselect("fully-learned", bad, "x")
        _one_line(err, message)


def test_reflown_changes_how_a_shipped_policy_flies_not_what_it_is(finished_run, tmp_path, monkeypatch):
    """``ship NAME --reflown``: the given integral and allocation fields replace the file's own (the
    rest kept), the symmetry is recorded, the tensors, training provenance and curves stay; without a shipped
    policy or anything to change, one line."""
    from quadrl.pipeline import ship as export
    from quadrl.policy.integral import IntegralSettings

    monkeypatch.setattr(export, "shipped_policy_path", lambda name: tmp_path / f"{name}.safetensors")
    with pytest.raises(ValueError) as err:
        export.reflown("fully-learned", "x", {"speed_m_s": 0.2})
    _one_line(err, "no 'fully-learned' policy is shipped")
    target = export.ship(finished_run, "fully-learned", command="quadrl train --controller fully-learned",
                         integral=IntegralSettings(radius_m=0.6))
    before = json.loads(target.with_suffix(".json").read_text())
    curve = target.with_suffix(".metrics.csv").read_bytes()
    export.reflown("fully-learned", "ship --reflown --integral-speed 0.2", {"speed_m_s": 0.2})
    actor, meta = load_actor(target, "fully-learned")
    trained, _ = load_actor(finished_run / POLICY, "fully-learned")
    assert all(torch.equal(a, b) for a, b in zip(actor.state_dict().values(), trained.state_dict().values()))
    assert meta["position_integral"] == IntegralSettings(radius_m=0.6, speed_m_s=0.2).to_dict()
    assert LearnedController("fully-learned", target).integral_settings.speed_m_s == 0.2
    after = json.loads(target.with_suffix(".json").read_text())
    assert after["position_integral"] == meta["position_integral"] and after["command"] == "ship --reflown --integral-speed 0.2"
    assert {k: v for k, v in after.items() if k not in ("position_integral", "command")} == \
        {k: v for k, v in before.items() if k not in ("position_integral", "command")}
    assert target.with_suffix(".metrics.csv").read_bytes() == curve
    # the motor allocation: the module's settings, then one field over them, the rest kept
    from quadrl.policy.allocation import AllocationSettings

    export.reflown("fully-learned", "ship --reflown --motor-allocation", allocation={})
    assert load_actor(target, "fully-learned")[1]["motor_allocation"] == AllocationSettings().to_dict()
    export.reflown("fully-learned", "ship --reflown --allocation-floor 0.3", allocation={"floor": 0.3})
    flown = LearnedController("fully-learned", target)
    assert flown.allocation_settings == AllocationSettings(floor=0.3) and flown.integral_settings.speed_m_s == 0.2
    assert json.loads(target.with_suffix(".json").read_text())["motor_allocation"] == AllocationSettings(floor=0.3).to_dict()
    export.reflown("fully-learned", "ship --reflown --allocation-band 0.05 --allocation-yaw-free",
                   allocation={"band": 0.05, "yaw_free": True})
    assert LearnedController("fully-learned", target).allocation_settings == AllocationSettings(floor=0.3, band=0.05, yaw_free=True)
    for bad, message in (({"speed_m_s": 0.0}, "position_integral.speed_m_s = 0.0 must be a number in (0, 10]"),
                         ({}, "needs --integral-*, --symmetry or --motor-allocation")):
        kept = target.read_bytes()
        with pytest.raises(ValueError) as err:
            export.reflown("fully-learned", "x", bad)
        _one_line(err, message)
        assert target.read_bytes() == kept


def test_read_checked_refuses_another_kind(tmp_path):
    atomic_write_checked(tmp_path / "x", "tune-checkpoint", b"{}")
    with pytest.raises(ValueError) as err:
        read_checked(tmp_path / "x", "training-checkpoint", "do something")
    _one_line(err, "is a tune checkpoint, not a training checkpoint", "do something")
    assert bytes(read_checked(tmp_path / "x", "tune-checkpoint", "")) == b"{}"


# ------------------------------------------------------------------------------- tuning checkpoints
def _short(**kw):
    from quadrl.tune.cmaes import TuneConfig

    return TuneConfig(**{"controller": "pose-pid", "iterations": 3, "seed": 3, "vehicles": 2, "popsize": 4, "checkpoint_every": 1, "workers": 1, **kw})


@pytest.fixture(scope="module")
def finished_tune(tmp_path_factory):
    from quadrl.tune.cmaes import tune

    out = tmp_path_factory.mktemp("tune") / "pose.json"
    gains = tune(_short(), out, progress=False)
    return out, gains


def _copy_tune(out: Path, tmp: Path) -> Path:
    from quadrl.tune.cmaes import checkpoint_path

    target = tmp / out.name
    shutil.copyfile(checkpoint_path(out), checkpoint_path(target))
    return target


@pytest.mark.parametrize("how,fragment", [("empty", "is empty"), ("truncated", "truncated"), ("random", "not a tune checkpoint"),
                                          ("flipped", "SHA-256"), ("header-only", "truncated")])
def test_a_damaged_tune_checkpoint_is_refused_in_one_line(finished_tune, tmp_path, how, fragment):
    from quadrl.tune.cmaes import checkpoint_path, tune

    out = _copy_tune(finished_tune[0], tmp_path)
    ckpt = checkpoint_path(out)
    ckpt.write_bytes(_damaged(ckpt.read_bytes(), how))
    with pytest.raises(ValueError) as err:
        tune(_short(), out, resume=True, progress=False)
    _one_line(err, str(ckpt), fragment, "without --resume")


def test_the_tune_checkpoint_is_json_and_resuming_a_finished_run_rewrites_the_same_gains(finished_tune, tmp_path):
    from quadrl.tune.cmaes import checkpoint_path, tune

    out = _copy_tune(finished_tune[0], tmp_path)
    saved = json.loads(bytes(read_checked(checkpoint_path(out), "tune-checkpoint", "")))
    assert len(saved["iterations"]) == 3 and all(len(r["fitness"]) == 4 for r in saved["iterations"])
    again = tune(_short(), out, resume=True, progress=False)
    assert again.gains == finished_tune[1].gains and again.trajectory == finished_tune[1].trajectory


def test_tune_resume_with_fewer_iterations_than_done_is_refused(finished_tune, tmp_path, capsys):
    from quadrl.cli import main
    from quadrl.tune.cmaes import tune

    out = _copy_tune(finished_tune[0], tmp_path)
    with pytest.raises(ValueError) as err:
        tune(_short(iterations=2), out, resume=True, progress=False)
    _one_line(err, "has 3 iterations done, more than iterations = 2", "at least 3")
    assert not out.exists()  # nothing written
    code = main(["tune", "pose-pid", "--iterations", "1", "--vehicles", "2", "--popsize", "4", "--workers", "1", "--seed", "3",
                 "--out", str(out), "--resume", "--quiet"])
    assert code == 2 and "more than iterations = 1" in capsys.readouterr().err


def test_a_tampered_tune_checkpoint_is_caught_by_the_replay(finished_tune, tmp_path):
    """A checkpoint whose checksum was recomputed after its fitnesses were changed: the changed
    fitness steers pycma elsewhere, so the next replayed population misses its hash."""
    from quadrl.tune.cmaes import CHECKPOINT_KIND, checkpoint_path, tune

    out = _copy_tune(finished_tune[0], tmp_path)
    saved = json.loads(bytes(read_checked(checkpoint_path(out), CHECKPOINT_KIND, "")))
    saved["iterations"][0]["fitness"] = list(reversed(saved["iterations"][0]["fitness"]))
    atomic_write_checked(checkpoint_path(out), CHECKPOINT_KIND, json.dumps(saved).encode())
    with pytest.raises(ValueError) as err:
        tune(_short(), out, resume=True, progress=False)
    _one_line(err, "replaying iteration 2", "other candidates")


def test_a_legacy_pickled_tune_checkpoint_is_not_read(tmp_path):
    from quadrl.tune.cmaes import checkpoint_path, tune

    marker = tmp_path / "pwned"
    out = tmp_path / "pose.json"
    checkpoint_path(out).with_name(checkpoint_path(out).name + ".pkl").write_bytes(pickle.dumps(RunsCode(marker)))
    with pytest.raises(ValueError) as err:
        tune(_short(), out, resume=True, progress=False)
    _one_line(err, "older quadrl", "not read")
    assert not marker.exists()


# ------------------------------------------------------------------------------- reproduce --resume
@pytest.fixture(scope="module")
def finished_jobs(tmp_path_factory):
    from quadrl.report.experiments import ReproduceConfig, run_experiments

    out = tmp_path_factory.mktemp("jobs")
    config = ReproduceConfig(controllers=("pose-pid",), successes=2, max_tests=3, map_tests=3)
    results = run_experiments(config, out, progress=False)
    return out, config, results


def _cut_mid_row(path: Path):
    path.write_bytes(path.read_bytes()[:-7])


def _cut_rows(path: Path):
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:2]))


def _truncate_npz(path: Path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _summary_says_more(path: Path):
    summary = json.loads(path.read_text())
    summary["successes"] += 1
    path.write_text(json.dumps(summary))


DAMAGE = {
    "tests.csv cut mid-row": ("payload", "tests.csv", _cut_mid_row, "ends mid-row"),
    "tests.csv cut to fewer rows": ("waypoint-disturbed", "tests.csv", _cut_rows, "tests.csv has 1 tests"),
    "trajectories.npz truncated": ("waypoint", "trajectories.npz", _truncate_npz, "trajectories.npz is truncated or damaged"),
    "trajectories.npz missing": ("payload", "trajectories.npz", lambda p: p.unlink(), "trajectories.npz is missing"),
    "summary does not match": ("payload-undisturbed", "summary.json", _summary_says_more, "successes, its summary.json says"),
    "summary not JSON": ("map-waypoint", "summary.json", lambda p: p.write_text('{"tests": 3,'), "not readable JSON"),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_reproduce_resume_reruns_a_damaged_job_with_a_notice(finished_jobs, tmp_path, capsys, case):
    from quadrl.report.experiments import run_experiments
    from quadrl.report.reproduce import discard_damaged_jobs

    source, config, results = finished_jobs
    out = tmp_path / "out"
    shutil.copytree(source, out)
    experiment, name, damage, fragment = DAMAGE[case]
    folder = out / "experiments" / "pose-pid" / experiment
    original = (source / "experiments" / "pose-pid" / experiment / name).read_bytes()
    damage(folder / name)
    untouched = out / "experiments" / "pose-pid" / ("waypoint" if experiment != "waypoint" else "payload") / "summary.json"
    before = untouched.stat().st_mtime_ns
    assert discard_damaged_jobs(out) == [folder]
    notice = capsys.readouterr().err.strip().splitlines()
    assert len(notice) == 1 and fragment in notice[0] and f"pose-pid/{experiment}" in notice[0], notice
    again = run_experiments(config, out, progress=False, resume=True)
    assert untouched.stat().st_mtime_ns == before  # the whole jobs were reused
    if name != "summary.json":
        assert (folder / name).read_bytes() == original  # flown again: the same file
    key = ("pose-pid", experiment.removeprefix("map-"))
    fresh = (again.maps if experiment.startswith("map-") else again.experiments)[key]
    old = (results.maps if experiment.startswith("map-") else results.experiments)[key]
    assert fresh.summary["tests"] == old.summary["tests"] and fresh.summary["successes"] == old.summary["successes"]
    assert discard_damaged_jobs(out) == []  # whole again


def test_whole_jobs_pass_the_check(finished_jobs):
    from quadrl.report.reproduce import damaged_job

    source, config, _ = finished_jobs
    folders = sorted(p.parent for p in source.glob("experiments/*/*/summary.json"))
    assert len(folders) == 6 and all(damaged_job(f) is None for f in folders)


def test_reproduce_itself_discards_before_resuming(finished_jobs, tmp_path, capsys, monkeypatch):
    from quadrl.report import reproduce as module

    source, config, _ = finished_jobs
    out = tmp_path / "out"
    shutil.copytree(source, out)
    _cut_rows(out / "experiments/pose-pid/payload/tests.csv")
    seen = {}

    def stop(config, out, *, progress, resume):  # the experiments themselves are tested above
        seen["resume"] = resume
        seen["marker"] = (Path(out) / "experiments/pose-pid/payload/summary.json").exists()
        raise KeyboardInterrupt

    monkeypatch.setattr(module, "run_experiments", stop)
    with pytest.raises(KeyboardInterrupt):
        module.reproduce(config, out, progress=False, resume=True)
    assert seen == {"resume": True, "marker": False}
    assert "pose-pid/payload: tests.csv has 1 tests" in capsys.readouterr().err


def test_metrics_of_a_run_resumed_by_a_newer_quadrl_keep_every_column(tmp_path):
    # A checkpoint's early rows lack the columns a newer quadrl logs; the CSV holds them all,
    # the old rows' new cells empty (resuming such a run failed with a csv ValueError).
    import csv

    from quadrl.io import write_csv

    path = write_csv(tmp_path / "metrics.csv", [{"episode": 1, "test_return": -3.0},
                                                {"episode": 2, "test_return": -2.0, "test_discounted_return": -1.5}])
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0]) == ["episode", "test_return", "test_discounted_return"]
    assert rows[0]["test_discounted_return"] == "" and rows[1]["test_discounted_return"] == "-1.5"


def test_ship_command_line_errors_are_one_line(tmp_path, monkeypatch, capsys):
    """``python -m quadrl.pipeline.ship``: --reflown and --reselect together, --reflown with a
    RUN_DIR or with nothing to change, and a bad --integral-speed are refused in one line each,
    and the shipped file is left as it was."""
    from quadrl.pipeline import ship as export

    shipped = tmp_path / "adaptive.safetensors"
    shutil.copyfile(shipped_policy_path("adaptive"), shipped)
    shutil.copyfile(shipped_policy_path("adaptive").with_suffix(".json"), shipped.with_suffix(".json"))
    monkeypatch.setattr(export, "shipped_policy_path", lambda name: tmp_path / f"{name}.safetensors")
    before = shipped.read_bytes()
    for argv, says in ((["adaptive", "--reflown", "--reselect", "--command", "x"], "one at a time"),
                       (["RUN", "adaptive", "--reflown", "--command", "x"], "or --reflown (and no RUN_DIR)"),
                       (["adaptive", "--reflown", "--command", "x"], "--reflown needs --integral-*, --symmetry or --motor-allocation"),
                       (["adaptive", "--reflown", "--integral-speed", "-1", "--command", "x"],
                        "position_integral.speed_m_s = -1.0 must be a number in (0, 10]"),
                       (["adaptive", "--reflown", "--allocation-floor", "1", "--command", "x"],
                        "motor_allocation.floor = 1.0 must be a number in (0, 1)")):
        monkeypatch.setattr(sys, "argv", ["ship", *argv])
        with pytest.raises(SystemExit) as code:
            export.main()
        err = capsys.readouterr().err.strip().splitlines()
        assert code.value.code == 2 and says in err[-1], (argv, err)
        assert sum(not line.startswith("usage") and not line.startswith(" ") for line in err) == 1
    assert shipped.read_bytes() == before


def test_the_commit_in_provenance_says_when_the_code_differs_from_it(tmp_path):
    """Results name the commit that made them; one made by uncommitted changes to tracked files
    says so (``-dirty``), so no result claims a commit whose code did not make it."""
    from quadrl.io import git_commit

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                       check=True, capture_output=True)

    assert git_commit(tmp_path) == "unknown"
    git("init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    git("add", "a.py")
    git("commit", "-q", "-m", "one")
    head = git_commit(tmp_path)
    assert len(head) == 40 and not head.endswith("-dirty")
    (tmp_path / "notes.txt").write_text("untracked files are not code that ran\n")
    assert git_commit(tmp_path) == head
    (tmp_path / "a.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == f"{head}-dirty"
