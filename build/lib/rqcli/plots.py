"""Pictures as PNG files (matplotlib, Agg canvas; no display, no global pyplot state).

Trajectories: ``trajectory_plot({"prior": prior, "customized": model}, task, out="traj.png")``
runs each model on the same seeded episodes (episode ``i`` reset with ``seed + i``, actions
exactly as in ``rq eval``) and overlays what the add-on is about, one colour per model:

- CartPole: cart position x over time (the add-on keeps it near 0);
- MountainCar: car position over time (goal line drawn);
- Highway: lane over time, as a continuous lane coordinate (lane index + lateral offset /
  lane width), lane 0 (leftmost) on top as in the rendered view;
- Parking: x-y path of the ego car with the goal bay's side lines (the add-on's no-touch
  strips) drawn;
- Hopper: torso x vs height z; Ant, Humanoid: torso x-y path;
- any other env: the first observation component over time.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rqcli.errors import RQError

__all__ = ["TrajectoryKind", "trajectory_kind", "trajectory_plot"]

COLORS = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:gray",
)


def _new_figure(figsize=(7.0, 4.5)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, out: str | os.PathLike, dpi: int = 120) -> Path:
    from rqcli.io_utils import atomic_output

    out = Path(out)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise RQError(f"--out must end with .png, .pdf or .svg, got '{out.name}'")
    with atomic_output(out) as tmp:
        fig.savefig(tmp, dpi=dpi, format=out.suffix.lower().lstrip("."))
    return out


# ---- trajectories ----------------------------------------------------------------------
@dataclass(frozen=True)
class TrajectoryKind:
    """What to record per step and how to draw it. ``point(env, obs) -> (a, b)``: with
    ``over_time`` the plot is b against the step index (a unused), else b against a."""

    name: str
    xlabel: str
    ylabel: str
    point: Callable[[Any, Any], tuple[float, float]]
    over_time: bool
    equal_aspect: bool = False
    invert_y: bool = False
    title: str = ""


def _obs0(env, obs):
    return 0.0, float(np.asarray(obs, dtype=np.float64).reshape(-1)[0])


def _highway_lane(env, obs):
    u = env.unwrapped
    vehicle = u.vehicle
    lane = u.road.network.get_lane(vehicle.lane_index)
    _, lateral = lane.local_coordinates(vehicle.position)
    return 0.0, float(vehicle.lane_index[2] + lateral / lane.width)


def _parking_xy(env, obs):
    x, y = env.unwrapped.vehicle.position
    return float(x), float(y)


def _mujoco_xy(env, obs):
    qpos = env.unwrapped.data.qpos
    return float(qpos[0]), float(qpos[1])


def trajectory_kind(task) -> TrajectoryKind:
    """The trajectory a task is plotted with (see the module doc)."""
    env_id = task.env_id
    if env_id.startswith("CartPole"):
        return TrajectoryKind(
            "cart_x",
            "step",
            "cart position x [m]",
            _obs0,
            over_time=True,
            title="cart position over time",
        )
    if env_id.startswith("MountainCar"):
        return TrajectoryKind(
            "position",
            "step",
            "car position",
            _obs0,
            over_time=True,
            title="car position over time",
        )
    if task.name == "parking" or env_id.startswith("parking"):
        return TrajectoryKind(
            "xy",
            "x [m]",
            "y [m]",
            _parking_xy,
            over_time=False,
            equal_aspect=True,
            title="ego path and goal bay lines",
        )
    if task.family == "highway":
        return TrajectoryKind(
            "lane",
            "decision step",
            "lane (0 = leftmost)",
            _highway_lane,
            over_time=True,
            invert_y=True,
            title="lane over time",
        )
    if env_id.startswith("Hopper"):
        return TrajectoryKind(
            "xz",
            "torso x [m]",
            "torso height z [m]",
            _mujoco_xy,
            over_time=False,
            title="torso x vs height",
        )
    if task.family == "mujoco":
        return TrajectoryKind(
            "xy",
            "torso x [m]",
            "torso y [m]",
            _mujoco_xy,
            over_time=False,
            equal_aspect=True,
            title="torso x-y path",
        )
    return TrajectoryKind("obs0", "step", "obs[0]", _obs0, over_time=True, title="obs[0] over time")


def _record(
    policy, env, seed: int, kind: TrajectoryKind, deterministic: bool, max_steps: int | None
) -> dict:
    from rqcli.evaluation import rollout

    points: list[tuple[float, float]] = []
    extra: dict[str, Any] = {}

    def on_step(e, obs, info):
        if info is None and kind.name == "xy" and hasattr(e.unwrapped, "vehicle"):
            goal = e.unwrapped.vehicle.goal
            extra["goal"] = (np.array(goal.position, dtype=float), float(goal.heading))
        points.append(kind.point(e, obs))

    record = rollout(
        policy, env, seed, deterministic=deterministic, max_steps=max_steps, on_step=on_step
    )
    arr = np.asarray(points, dtype=np.float64)
    return {"seed": seed, "a": arr[:, 0], "b": arr[:, 1], "record": record, **extra}


def _draw_parking_goal(ax, goal) -> None:
    from matplotlib.patches import Polygon

    from rqcli.tasks.parking import bay_lines

    position, heading = goal
    for corners in bay_lines(position, heading):
        ax.add_patch(
            Polygon(
                corners, closed=True, facecolor="black", edgecolor="black", linewidth=1.0, zorder=1
            )
        )
    ax.plot([position[0]], [position[1]], marker="+", color="black", markersize=10, zorder=1)


def trajectory_plot(
    models: dict[str, Any],
    task,
    episodes: int = 1,
    seed: int = 0,
    out: str | os.PathLike = "trajectories.png",
    deterministic: bool = True,
    max_steps: int | None = None,
    title: str | None = None,
) -> dict[str, Any]:
    """Overlay the trajectories of several models (label -> model or zip path) on one plot.

    Every model runs the same episodes (seeds ``seed .. seed + episodes - 1``). Returns
    ``{"path": Path, "kind": name, "trajectories": {label: [{"seed", "a", "b", "record"}]}}``
    where ``b`` against the step index (or against ``a`` for x-y kinds) is what is drawn and
    ``record`` is the episode's eval record (None if ``max_steps`` cut it short).
    """
    from rqcli.channels import make_env
    from rqcli.evaluation import as_policy
    from rqcli.tasks import get_task

    if not isinstance(models, dict) or not models:
        raise RQError("trajectory_plot needs at least one model ({label: model})")
    if not isinstance(episodes, int) or episodes < 1:
        raise RQError(f"--episodes must be a positive integer, got {episodes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise RQError(f"--seed must be a non-negative integer, got {seed!r}")
    task_obj = get_task(task) if isinstance(task, str) else task
    kind = trajectory_kind(task_obj)
    trajectories: dict[str, list[dict]] = {}
    for label, model in models.items():
        policy = as_policy(model, task_obj)
        env = make_env(task_obj, None, channel="basic", monitor=False)
        try:
            trajectories[str(label)] = [
                _record(policy, env, seed + i, kind, deterministic, max_steps)
                for i in range(episodes)
            ]
        finally:
            env.close()

    metric = task_obj.metrics[0] if task_obj.metrics else None
    side = episodes > 1 and metric is not None
    fig = _new_figure(figsize=(11, 4.8)) if side else _new_figure()
    ax = fig.add_subplot(1, 2 if side else 1, 1)
    goals_drawn: set[int] = set()
    for (label, trajs), color in zip(
        trajectories.items(), _cycle(COLORS, len(trajectories)), strict=True
    ):
        for k, traj in enumerate(trajs):
            if "goal" in traj and traj["seed"] not in goals_drawn:
                _draw_parking_goal(ax, traj["goal"])
                goals_drawn.add(traj["seed"])
            xs = np.arange(len(traj["b"])) if kind.over_time else traj["a"]
            ys = traj["b"]
            alpha = 0.9 if episodes == 1 else max(0.35, 0.9 / np.sqrt(episodes))
            ax.plot(
                xs,
                ys,
                color=color,
                alpha=alpha,
                linewidth=1.5,
                label=label if k == 0 else None,
                zorder=2,
            )
            ax.plot(
                [xs[-1]], [ys[-1]], marker="o", markersize=3, color=color, alpha=alpha, zorder=3
            )
            if not kind.over_time:
                ax.plot(
                    [xs[0]], [ys[0]], marker="s", markersize=4, color=color, alpha=alpha, zorder=3
                )
    if kind.name == "cart_x":
        ax.axhline(0.0, color="gray", linewidth=0.8, linestyle="--")
        limit = float(getattr(task_obj.make().unwrapped, "x_threshold", 2.4))
        for k, y in enumerate((-limit, limit)):
            label = f"track limit ±{limit:g}" if k == 0 else None
            ax.axhline(y, color="crimson", linewidth=1.0, linestyle=":", label=label)
    if kind.name == "position" and task_obj.env_id.startswith("MountainCar"):
        ax.axhline(0.45, color="gray", linewidth=0.8, linestyle="--", label="goal")
    if kind.name == "lane":
        lanes = int(task_obj.config.get("lanes_count", 3)) if task_obj.config else 3
        ax.set_yticks(range(lanes))
        ax.set_ylim(-0.6, lanes - 0.4)
    if kind.invert_y:
        ax.invert_yaxis()
    if kind.equal_aspect:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(kind.xlabel)
    ax.set_ylabel(kind.ylabel)
    seeds = f"seed {seed}" if episodes == 1 else f"seeds {seed}-{seed + episodes - 1}"
    ax.set_title(title or f"{task_obj.name}: {kind.title or kind.ylabel} ({seeds})")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if side:  # what the numbers say: each policy's distribution of the metric over the episodes
        _metric_panel(fig.add_subplot(1, 2, 2), trajectories, metric)
    path = _save(fig, out)
    return {"path": path, "kind": kind.name, "trajectories": trajectories}


def _metric_panel(ax, trajectories: dict[str, list[dict]], metric) -> None:
    """One box per policy: the episodes' values of the task's metric, each episode a dot."""
    labels, values = [], []
    for label, trajs in trajectories.items():
        vals = [t["record"][metric.name] for t in trajs if t["record"] is not None]
        labels.append(label)
        values.append(vals)
    colors = _cycle(COLORS, len(labels))
    ax.boxplot(values, widths=0.5, showmeans=True)
    rng = np.random.default_rng(0)
    for k, (vals, color) in enumerate(zip(values, colors, strict=True)):
        x = k + 1 + rng.uniform(-0.12, 0.12, len(vals))
        ax.scatter(x, vals, s=12, color=color, alpha=0.7, zorder=3)
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
    ax.set_ylabel(metric.description or metric.name)
    n = max((len(v) for v in values), default=0)
    ax.set_title(f"{metric.name} per episode ({n} episodes; triangle = mean)", fontsize=9)
    ax.grid(axis="y", alpha=0.3)


def _cycle(colors, n: int) -> list[str]:
    return [colors[i % len(colors)] for i in range(n)]
