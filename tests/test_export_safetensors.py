"""``quadrl export --format safetensors``: the project's own policy format (quadrl.policy.file),
byte-identical for the same input, loaded by ``quadrl.controllers.load(..., policy=PATH)`` into a
controller that acts as the source does, bit for bit; a legacy ``.pt`` policy converts."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from quadrl import controllers
from quadrl.cli import main
from quadrl.controllers.base import Targets
from quadrl.deploy import export
from quadrl.deploy.parity import synthetic_observations


def _actions(controller, obs: np.ndarray) -> np.ndarray:
    n = len(obs)
    controller.reset(n, 1.0 / 40.0)
    return controller.act(obs, Targets(np.zeros((n, 3)), np.zeros(n), np.ones(n, bool)))


@pytest.mark.parametrize("name", ["fully-learned", "cascade"])
def test_exported_policy_flies_as_the_shipped_one(name, tmp_path):
    out = export(name, "safetensors", tmp_path / f"{name}.safetensors")[0]
    again = export(name, "safetensors", tmp_path / f"{name}-again.safetensors")[0]
    assert out.read_bytes() == again.read_bytes()
    obs = synthetic_observations(2000, seed=1)
    assert np.array_equal(_actions(controllers.load(name, policy=out), obs), _actions(controllers.load(name), obs))


def test_a_legacy_pt_policy_converts(tmp_path):
    shipped = controllers.load("cascade")
    legacy = tmp_path / "old.pt"
    torch.save({"actor": shipped.actor.state_dict(), "hidden": [256, 256], "controller": "cascade",
                "preset": "fast", "seed": 0, "velocity_gains": shipped.metadata.get("velocity_gains")}, legacy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy reader says it is legacy
        assert main(["export", "--controller", "cascade", "--policy", str(legacy), "--format", "safetensors",
                     "--out", str(tmp_path / "new.safetensors")]) == 0
    converted = controllers.load("cascade", policy=tmp_path / "new.safetensors")
    obs = synthetic_observations(2000, seed=2)
    assert np.array_equal(_actions(converted, obs), _actions(shipped, obs))


def test_safetensors_output_must_be_named_so(tmp_path, capsys):
    assert main(["export", "--controller", "fixed", "--format", "safetensors", "--out", str(tmp_path / "p.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert "NAME.safetensors" in err and "\n" not in err
    assert not list(tmp_path.iterdir())


def test_a_policy_file_holds_no_integral_choice(tmp_path):
    """The position integral is the controller's, chosen where the file is loaded (``integral=``
    of ``controllers.load``): a policy file exported "without it" would only pretend, so that is
    refused in one line."""
    with pytest.raises(ValueError, match="integral=False") as error:
        export("fixed", "safetensors", tmp_path / "p.safetensors", integral=False)
    assert "\n" not in str(error.value) and not list(tmp_path.iterdir())
    out = export("fixed", "safetensors", tmp_path / "p.safetensors")[0]
    obs = synthetic_observations(500, seed=3)
    assert np.array_equal(_actions(controllers.load("fixed", policy=out, integral=False), obs),
                          _actions(controllers.load("fixed", integral=False), obs))
