"""What a newcomer meets in the first hour: shipped priors by name and without --task, add-on
feature names listed, hints that say which way to turn a knob, logs that read well in a file."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _rq(*args, cwd=None):
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [sys.executable, "-m", "rqcli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd or REPO,
        env=env,
    )


def test_a_shipped_prior_by_name_and_by_path_needs_no_task(tmp_path):
    by_name = _rq("eval", "cartpole/soft-dqn", "--episodes", "2", "--json", cwd=tmp_path)
    assert by_name.returncode == 0, by_name.stderr
    by_path = _rq("eval", REPO / "priors/cartpole/soft-dqn.zip", "--episodes", "2", "--json")
    assert by_path.returncode == 0, by_path.stderr
    a, b = json.loads(by_name.stdout), json.loads(by_path.stdout)
    assert a["task"] == b["task"] == "cartpole" and a["basic_return"] == b["basic_return"]
    missing = _rq("eval", "cartpole/nosuch", cwd=tmp_path)
    assert missing.returncode == 2 and "cartpole/soft-dqn" in missing.stderr  # names the shipped


def test_an_rq_zip_names_its_task(tmp_path):
    from rqcli.inputs import infer_task
    from rqcli.training import train_prior

    run = train_prior("cartpole", "soft-dqn", timesteps=64, out=tmp_path / "run", eval_episodes=0,
                      progress=False, hp=["learning_starts=32", "policy_kwargs=dict(net_arch=[8])"])  # fmt: skip
    alone = tmp_path / "copied.zip"
    alone.write_bytes(run.model_path.read_bytes())  # no run directory, no card beside it
    assert infer_task(alone, None, None).name == "cartpole"


def test_envs_lists_the_addon_feature_names():
    proc = _rq("envs", "--json")
    rows = {r["task"]: r for r in json.loads(proc.stdout)}
    assert rows["cartpole"]["addon_features"][:2] == ["x", "x_dot"]
    assert "force" in rows["mountaincar"]["addon_features"]
    text = _rq("envs").stdout
    assert "add-on features: x, x_dot, theta, theta_dot, abs_x" in text


def test_an_addon_without_a_task_says_how_to_fix_it(tmp_path):
    from rqcli.addons import AddonError, load_addon

    (tmp_path / "a.yaml").write_text("expression: -abs(x)\n")
    with pytest.raises(AddonError, match="add `task: <name>` to it or pass --task"):
        load_addon(tmp_path / "a.yaml")
    assert load_addon(tmp_path / "a.yaml", "cartpole").task == "cartpole"


def test_plan_render_and_eval_play_the_same_episodes_by_default():
    import typer

    from rqcli.cli.app import app

    cmd = typer.main.get_command(app)
    seeds = {
        name: next(p.default for p in cmd.commands[name].params if p.name == "seed")
        for name in ("eval", "plan", "render", "trajectories")
    }
    assert set(seeds.values()) == {1_000_000}, seeds


def test_the_kept_line_says_which_way_to_turn_omega():
    from rqcli.task_kept import knob_hint

    kept = {"prior": {"addon_return": -10.0}, "customized": {"addon_return": -9.8}}
    assert "lower --omega-prime" in knob_hint(kept, {})
    assert (
        knob_hint({"prior": {"addon_return": -10.0}, "customized": {"addon_return": -6.0}}, {})
        is None
    )
    assert "raise --omega-prime" in knob_hint(kept, {"deterministic": "basic return"})


def test_progress_in_a_log_is_plain_lines():
    from rqcli.progress import PlainProgress

    out = io.StringIO()
    bar = PlainProgress("steps", ("{task.fields[episodes]} ep",), every_s=1e9, stream=out)
    bar.start()
    task = bar.add_task("cartpole soft-dqn", total=1000, episodes=0)
    for step in range(0, 1001, 50):
        bar.update(task, completed=step, episodes=step // 100)
    bar.stop()
    lines = out.getvalue().splitlines()
    assert 11 <= len(lines) <= 13  # one per tenth (and the last one again at stop)
    assert lines[5].startswith("cartpole soft-dqn: 500/1000 steps (50 %)") and "5 ep" in lines[5]
    assert "…" not in out.getvalue() and "\x1b" not in out.getvalue()


def _help(command: str, columns: int) -> str:
    env = {**os.environ, "COLUMNS": str(columns)}
    proc = subprocess.run(
        [sys.executable, "-m", "rqcli", command, "--help"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    return proc.stdout


def test_help_names_flags_whole():
    plan = _help("plan", 100)
    assert "--no-no-" not in plan and "--no-prior-in-tree" in plan
    assert "--prior-temperature" in _help("customize", 80)


def test_trajectories_draw_the_users_target(tmp_path):
    from rqcli.plots import trajectory_plot

    result = trajectory_plot({"prior": REPO / "priors/cartpole/soft-dqn.zip"}, "cartpole",
                             out=tmp_path / "t.png", max_steps=20, targets={"0.5": 0.5})  # fmt: skip
    assert "target 0.5" in result["legend"] and result["path"].stat().st_size > 0


def test_tables_printed_into_a_file_are_not_folded_at_80_columns():
    code = (
        "from rqcli.cli.app import console; "
        "console.print(open('benchmarks/results/demo/compare/results.md').read())"
    )
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO, timeout=60
    )
    rows = [line for line in proc.stdout.splitlines() if line.startswith("|")]
    source = (REPO / "benchmarks/results/demo/compare/results.md").read_text()
    assert rows == [line for line in source.splitlines() if line.startswith("|")]
