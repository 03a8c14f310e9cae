"""Headless videos and trajectory plots."""

import gymnasium as gym
import imageio.v2 as imageio
import imageio.v3 as iio
import numpy as np
import pytest
from PIL import Image, ImageSequence

from rqcli.errors import RQError
from rqcli.plots import trajectory_plot
from rqcli.render import render_episodes
from rqcli.tasks import get_task


class ConstantModel:
    def __init__(self, action):
        self.action = action

    def predict(self, obs, deterministic=True):
        return np.repeat(np.asarray(self.action)[None], len(obs), axis=0), None


def cartpole_steps(action, seed, cap):
    env = gym.make("CartPole-v1")
    env.reset(seed=seed)
    for t in range(1, cap + 1):
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            return t
    return cap


@pytest.fixture(scope="module")
def cartpole():
    return get_task("cartpole")


def test_gif_of_one_short_episode(tmp_path, cartpole):
    out = tmp_path / "pole.gif"
    result = render_episodes(ConstantModel(0), cartpole, episodes=1, seed=0, out=out, max_steps=30)
    steps = cartpole_steps(0, seed=0, cap=30)
    assert result.path == out and out.stat().st_size > 0
    assert result.frames == 1 + steps  # the reset frame + one per step
    frames = iio.imread(out, index=None)
    assert frames.ndim == 4 and frames.shape[1:] == (400, 600, 3) and frames.std() > 0
    # Pillow merges identical consecutive frames (summing their durations): the play time
    # still accounts for every rendered frame at CartPole's 50 fps.
    with Image.open(out) as im:
        durations = [f.info["duration"] for f in ImageSequence.Iterator(im)]
    assert len(durations) == len(frames) <= result.frames
    assert sum(durations) == pytest.approx(result.frames * 20, abs=1)
    assert [p.name for p in tmp_path.iterdir()] == ["pole.gif"]  # no temp file left


def test_mp4_has_exact_frame_count_and_every(tmp_path, cartpole):
    out = tmp_path / "pole.mp4"
    result = render_episodes(
        ConstantModel(1), cartpole, episodes=2, seed=4, out=out, max_steps=30, every=2, fps=10
    )
    expected = 0
    for seed in (4, 5):
        steps = cartpole_steps(1, seed, 30)
        expected += len([t for t in range(steps + 1) if t % 2 == 0 or t == steps])
    assert result.frames == expected
    reader = imageio.get_reader(out)
    try:
        assert reader.count_frames() == expected
        assert reader.get_meta_data()["fps"] == pytest.approx(10)
    finally:
        reader.close()


def test_bad_render_arguments(tmp_path, cartpole):
    with pytest.raises(RQError, match="gif or .mp4"):
        render_episodes(ConstantModel(0), cartpole, out=tmp_path / "x.avi")
    with pytest.raises(RQError, match="episodes"):
        render_episodes(ConstantModel(0), cartpole, episodes=0, out=tmp_path / "x.gif")


def test_cartpole_trajectory_png_with_two_models(tmp_path, cartpole):
    out = tmp_path / "traj.png"
    result = trajectory_plot(
        {"left": ConstantModel(0), "right": ConstantModel(1)}, cartpole, episodes=2, seed=0, out=out
    )
    assert result["path"] == out and out.stat().st_size > 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    left, right = result["trajectories"]["left"], result["trajectories"]["right"]
    assert [t["seed"] for t in left] == [0, 1]
    for lt, rt in zip(left, right, strict=True):
        assert lt["b"][0] == rt["b"][0]  # same seed, same start
        assert lt["b"][-1] < lt["b"][0] < rt["b"][-1]  # pushing left vs right
        assert len(lt["b"]) == lt["record"]["length"] + 1
    img = iio.imread(out)
    assert img.shape[0] > 100 and img.shape[1] > 100


def test_parking_trajectory_draws_goal_bay(tmp_path):
    task = get_task("parking")
    out = tmp_path / "parking.png"
    result = trajectory_plot(
        {"still": ConstantModel(np.zeros(2, dtype=np.float32))}, task, out=out, max_steps=3
    )
    traj = result["trajectories"]["still"][0]
    assert result["kind"] == "xy" and "goal" in traj and traj["record"] is None
    assert out.stat().st_size > 0
