"""Headless videos of a policy: ``render_episodes(model, task, out="run.gif" | "run.mp4")``.

Envs are made with ``render_mode="rgb_array"``; nothing needs a display:

- MuJoCo renders through EGL (``MUJOCO_GL=egl``, set here unless already set; it must be set
  before mujoco is first imported, so the CLI should set it at start-up as well);
- highway-env / classic control draw with pygame; ``SDL_VIDEODRIVER=offscreen`` is used
  unless already set (never ``dummy``: highway-env then draws blank frames).

Episode ``i`` is reset with ``seed + i`` and acted on exactly as ``rq eval`` does
(:func:`rqcli.evaluation.rollout`), so the video shows the evaluated episodes. Frames: one
after the reset and one after each (kept) step, all episodes in one file. GIF via Pillow
(frame rate capped at 50 fps, the most GIF players honour), MP4 via imageio-ffmpeg (H.264).
The file is written to a temporary name and moved into place.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rqcli.addons import AddOn, load_addon
from rqcli.checks import check_count, check_optional_count, check_seed
from rqcli.errors import RQError
from rqcli.run_dirs import check_place

os.environ.setdefault("MUJOCO_GL", "egl")

__all__ = ["RenderResult", "render_episodes", "FORMATS"]

FORMATS = (".gif", ".mp4")
GIF_MAX_FPS = 50


class RenderResult(NamedTuple):
    path: Path
    frames: int


def _headless_env_vars() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


def _default_fps(env) -> float:
    fps = env.metadata.get("render_fps") or 30
    return float(fps)


class _FrameWriter:
    """Collects frames for a GIF (Pillow needs them all) or streams them to ffmpeg for MP4."""

    def __init__(self, path: Path, fmt: str, fps: float):
        import imageio.v2 as imageio

        self.fmt, self.fps, self.count, self.frames = fmt, fps, 0, []
        self._mp4 = None
        if fmt == ".mp4":
            # H.264 needs even sizes; macro_block_size=2 pads to even instead of 16-multiples
            self._mp4 = imageio.get_writer(
                path,
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec="libx264",
                pixelformat="yuv420p",
                macro_block_size=2,
                quality=7,
            )
        self.path = path

    def add(self, frame) -> None:
        if frame is None:
            raise RQError(
                "the env returned no frame from render(); it does not support rgb_array rendering"
            )
        frame = np.asarray(frame, dtype=np.uint8)
        if self._mp4 is not None:
            self._mp4.append_data(frame)
        else:
            self.frames.append(frame)
        self.count += 1

    def close(self) -> None:
        if self._mp4 is not None:
            self._mp4.close()
            return
        import imageio.v3 as iio

        if not self.frames:
            raise RQError("no frames were rendered")
        iio.imwrite(
            self.path,
            np.stack(self.frames),
            extension=".gif",
            plugin="pillow",
            duration=1000.0 / self.fps,
            loop=0,
        )

    def abort(self) -> None:
        if self._mp4 is not None:
            try:
                self._mp4.close()
            except Exception:  # noqa: BLE001
                pass


def overlay(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` with ``text`` in white on a dark band along its top edge."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(np.ascontiguousarray(frame))
    draw = ImageDraw.Draw(image)
    left, top, right, bottom = draw.textbbox((4, 3), text)
    draw.rectangle((0, 0, min(image.width, right + 4), bottom + 3), fill=(0, 0, 0))
    draw.text((4, 3), text, fill=(255, 255, 255))
    return np.asarray(image)


def render_episodes(
    model,
    task,
    episodes: int = 1,
    seed: int = 0,
    out: str | os.PathLike = "episode.gif",
    max_steps: int | None = None,
    fps: float | None = None,
    every: int = 1,
    deterministic: bool = True,
    addon=None,
) -> RenderResult:
    """Render ``episodes`` episodes of ``model`` on ``task`` into one GIF or MP4 at ``out``.

    ``model``: an object with SB3's ``predict`` or a path to a zip; ``task``: a Task or name.
    ``max_steps`` caps each episode's steps; ``fps`` defaults to the env's ``render_fps``
    (GIF: at most 50); ``every=k`` keeps one frame in k steps (plus each episode's first and
    last frame). Every frame shows the episode, the step and the returns so far (basic, and
    the add-on's when ``addon``, an AddOn or its file, is given). Returns
    ``RenderResult(path, frames)``.
    """
    from rqcli.channels import make_env
    from rqcli.evaluation import as_policy, rollout
    from rqcli.io_utils import atomic_output
    from rqcli.tasks import get_task

    out = Path(out)
    fmt = out.suffix.lower()
    if fmt not in FORMATS:
        raise RQError(f"--out must end with .gif or .mp4, got '{out.name}'")
    if out.is_dir():
        raise RQError(f"--out {out} is a directory; give a file name ending in .gif or .mp4")
    check_place(out.parent)  # not under a file, writable
    episodes = check_count(episodes, "--episodes")
    max_steps = check_optional_count(max_steps, "--max-steps")
    every = check_count(every, "--every")
    if fps is not None and not 0 < fps < 1000:
        raise RQError(f"--fps must be in (0, 1000), got {fps!r}")
    seed = check_seed(seed)
    task_obj = get_task(task) if isinstance(task, str) else task
    _headless_env_vars()
    policy = as_policy(model, task_obj)
    if addon is not None and not isinstance(addon, AddOn):
        addon = load_addon(addon, task_obj)
    env = make_env(task_obj, addon, channel="basic", monitor=False, render_mode="rgb_array")
    try:
        rate = float(fps) if fps is not None else _default_fps(env)
        if fmt == ".gif":
            rate = min(rate, GIF_MAX_FPS)
        with atomic_output(out) as tmp:
            writer = _FrameWriter(tmp, fmt, rate)
            try:
                for i in range(episodes):
                    step = {"t": 0, "basic": 0.0, "addon": 0.0}

                    def on_step(e, obs, info, step=step, i=i):
                        # keep step 0 (the reset), every k-th step, and the last step
                        t = step["t"]
                        step["t"] += 1
                        if info is not None and "rq" in info:
                            step["basic"] += info["rq"]["basic"]
                            step["addon"] += info["rq"]["addon"]
                        last = (
                            info is not None
                            and bool(info.get("rq_episode"))
                            or (max_steps is not None and t == max_steps)
                        )
                        if t % every == 0 or last:
                            text = f"episode {i + 1}  step {t}  basic return {step['basic']:.1f}"
                            if addon is not None:
                                text += f"  add-on return {step['addon']:.2f}"
                            writer.add(overlay(e.render(), text))

                    rollout(
                        policy,
                        env,
                        seed + i,
                        deterministic=deterministic,
                        max_steps=max_steps,
                        on_step=on_step,
                    )
                writer.close()
            except BaseException:
                writer.abort()
                raise
    finally:
        env.close()
    return RenderResult(out, writer.count)
