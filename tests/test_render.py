"""Flight pictures: the environments' ``rgb_array`` render mode and ``quadrl render``'s GIF."""

import re

import gymnasium
import numpy as np
import pytest
from PIL import Image

from quadrl import controllers
from quadrl.cli import main
from quadrl.envs import WaypointEnv
from quadrl.envs.render import write_gif
from quadrl.eval.render import render_flight


def expected_frames(steps: int, stride: int) -> int:
    """The first state, every ``stride``-th step before the last, and the last."""
    return 1 + (steps - 1) // stride + 1


def test_render_mode_rgb_array_draws_the_vehicle():
    env = gymnasium.make("quadrl/PayloadCourse-v0", render_mode="rgb_array")
    env.reset(seed=3)
    first = env.render()
    assert first.shape == (480, 480, 3) and first.dtype == np.uint8
    for _ in range(20):
        env.step(np.full(4, 0.3, dtype=np.float32))  # climbs: the picture must change
    assert np.abs(env.render().astype(int) - first.astype(int)).sum() > 0
    env.close()
    plain = gymnasium.make("quadrl/Waypoint-v0")
    plain.reset(seed=0)
    assert plain.render() is None  # no render mode, no picture


def test_bad_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        WaypointEnv(render_mode="ansi")


def test_render_flight_frame_count_and_gif(tmp_path):
    frames, row = render_flight(controllers.load("pose-pid"), "waypoint", seed=2, fps=10, size_px=160)
    assert row["steps"] == 500 and row["success"]  # the waypoint experiment's full 12.5 s
    assert len(frames) == expected_frames(500, stride=4)  # 40 Hz control, 10 fps
    path = write_gif(tmp_path / "flight.gif", frames, fps=10)
    with Image.open(path) as gif:
        assert gif.n_frames == len(frames)
        assert gif.size == (160, 160)


def test_render_command_writes_the_gif(tmp_path, capsys):
    out = tmp_path / "flight.gif"
    assert main(["render", "--controller", "hover", "--task", "payload", "--seed", "1", "--fps", "20", "--size", "96", "--out", str(out)]) == 0
    message = capsys.readouterr().out
    steps = int(re.search(r"after (\d+) steps", message).group(1))
    frames = int(re.search(r"\((\d+) frames", message).group(1))
    assert frames == expected_frames(steps, stride=2)
    with Image.open(out) as gif:
        assert gif.n_frames == frames


def test_render_flight_is_test_0_of_evaluate():
    from quadrl.eval.protocol import EvaluationConfig, evaluate

    _, row = render_flight(controllers.load("pose-pid"), "payload", seed=4, fps=1, size_px=64)
    first = evaluate(controllers.load("pose-pid"), EvaluationConfig(task="payload", seed=4, successes=1, max_tests=1), progress=False).rows[0]
    assert {k: v for k, v in row.items() if k != "steps"} == first


def test_render_bad_fps(capsys, tmp_path):
    assert main(["render", "--controller", "hover", "--fps", "0", "--out", str(tmp_path / "a.gif")]) == 2
    assert "fps = 0.0 must be > 0" in capsys.readouterr().err
    assert main(["render", "--controller", "hover", "--fps", "100", "--out", str(tmp_path / "b.gif")]) == 2
    assert "fps = 100.0 must be in (0, 40]" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written
