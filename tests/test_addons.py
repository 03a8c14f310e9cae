import numpy as np
import pytest
from typer.testing import CliRunner

from rqcli.addon_check import check_addon
from rqcli.addons import AddonError, load_addon
from rqcli.channels import make_env
from rqcli.tasks import TASKS
from rqcli.tasks.base import REWARDS_DIR


def _rollout_values(task_name, files, steps=150, seed=0):
    """Add-on values of several files on one shared random trajectory."""
    task = TASKS[task_name]
    addons = [load_addon(REWARDS_DIR / f, task) for f in files]
    env = make_env(task, addons[0], channel="total", monitor=False)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [[] for _ in addons]
    for _ in range(steps):
        prev = env.unwrapped_obs if hasattr(env, "unwrapped_obs") else env._obs
        action = env.action_space.sample()
        obs, _, term, trunc, info = env.step(action)
        raw_info = {k: v for k, v in info.items() if not k.startswith("rq")}
        for i, a in enumerate(addons):
            out[i].append(a(prev, action, obs, raw_info, info["rq_features"]))
        if term or trunc:
            env.reset()
    return [np.array(v) for v in out]


@pytest.mark.parametrize(
    ("task", "files"),
    [
        ("cartpole", ["cartpole_center.yaml", "cartpole_center.py"]),
        ("mountaincar", ["mountaincar_no_negative.yaml", "mountaincar_no_negative.py"]),
        ("highway-fast", ["highway_right_lane.yaml", "highway_right_lane.py"]),
        ("parking", ["parking_bay_lines.yaml", "parking_bay_lines.py"]),
        ("humanoid", ["humanoid_y_velocity.yaml", "humanoid_y_velocity.py"]),
    ],
)
def test_yaml_and_python_forms_agree(task, files):
    a, b = _rollout_values(task, files, steps=60 if task == "highway-fast" else 150)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(a))


def test_parking_forms_agree_on_violations():
    # drive straight ahead from several headings so that some steps touch bay lines
    task = TASKS["parking"]
    yml = load_addon(REWARDS_DIR / "parking_bay_lines.yaml", task)
    py = load_addon(REWARDS_DIR / "parking_bay_lines.py", task)
    env = make_env(task, yml, channel="total", monitor=False)
    hits = 0
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        goal = env.unwrapped.vehicle.goal
        lateral = np.array([-np.sin(goal.heading), np.cos(goal.heading)])
        env.unwrapped.vehicle.position = (
            goal.position
            + 2.0 * lateral
            - 6 * np.array([np.cos(goal.heading), np.sin(goal.heading)])
        )
        env.unwrapped.vehicle.heading = goal.heading
        for _ in range(15):
            prev = env._obs
            obs, _, term, trunc, info = env.step(np.array([0.3, 0.0], dtype=np.float32))
            v_yaml = info["rq"]["addon"]
            v_py = py(prev, None, obs, {}, info["rq_features"])
            assert v_yaml == v_py
            hits += v_yaml < 0
            if term or trunc:
                break
    assert hits > 0


@pytest.mark.parametrize("path", sorted(REWARDS_DIR.glob("*.*")))
def test_every_shipped_addon_loads_for_its_task(path):
    addon = load_addon(path)
    assert addon.task in TASKS


def test_bad_files(tmp_path):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("name: x\nexpression: [unclosed\n")
    with pytest.raises(AddonError, match="malformed YAML"):
        load_addon(bad_yaml, "cartpole")
    no_expr = tmp_path / "noexpr.yaml"
    no_expr.write_text("name: x\n")
    with pytest.raises(AddonError, match="no 'expression'"):
        load_addon(no_expr, "cartpole")
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("expression: -abs(lane_index)\n")
    with pytest.raises(AddonError, match="unknown name 'lane_index'"):
        load_addon(unknown, "cartpole")
    wrong_task = REWARDS_DIR / "highway_right_lane.yaml"
    with pytest.raises(AddonError, match="written for task 'highway'"):
        load_addon(wrong_task, "cartpole")
    with pytest.raises(AddonError, match="not found"):
        load_addon(tmp_path / "missing.yaml", "cartpole")
    no_fn = tmp_path / "nofn.py"
    no_fn.write_text("x = 1\n")
    with pytest.raises(AddonError, match="must define addon_reward"):
        load_addon(no_fn, "cartpole")


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("return float('nan')", "must be finite"),
        ("return float('inf')", "must be finite"),
        ("return [1.0, 2.0]", "shape"),
        ("return 'abc'", "must return one finite number"),
        ("raise ValueError('boom')", "raised ValueError: boom"),
    ],
)
def test_bad_python_returns_name_the_file_and_value(tmp_path, body, message):
    f = tmp_path / "bad_addon.py"
    f.write_text(f"def addon_reward(obs, action, next_obs, info):\n    {body}\n")
    addon = load_addon(f, "cartpole")
    with pytest.raises(AddonError, match=message) as err:
        addon(np.zeros(4), 0, np.zeros(4), {}, {})
    assert "bad_addon.py" in str(err.value)


def test_check_addon_reports_stats():
    result = check_addon(REWARDS_DIR / "cartpole_center.yaml", "cartpole", steps=100)
    s = result["per_step"]["addon"]
    assert s["min"] <= s["mean"] <= s["max"] <= 0.0
    assert result["steps"] == 100 and result["episodes_finished"] >= 1
    assert result["errors"] == [] and result["warnings"] == []


def test_check_addon_reports_a_failing_step_and_a_constant_addon(tmp_path):
    # raises only once the cart has moved right: the error names the step, not step 0
    moody = tmp_path / "moody.py"
    moody.write_text(
        "TASK = 'cartpole'\n"
        "def addon_reward(obs, action, next_obs, info):\n"
        "    if abs(next_obs[0]) > 0.05:\n"
        "        raise ZeroDivisionError('boom')\n"
        "    return 0.0\n"
    )
    result = check_addon(moody, "cartpole", steps=200)
    assert len(result["errors"]) == 1
    assert "ZeroDivisionError: boom" in result["errors"][0] and "moody.py" in result["errors"][0]
    step = int(result["errors"][0].split(":")[0].removeprefix("step "))
    assert 0 < step == result["steps"] < 200
    const = tmp_path / "const.yaml"
    const.write_text("task: cartpole\nexpression: 0 * x\n")
    result = check_addon(const, "cartpole", steps=50)
    assert result["errors"] == [] and "constant" in result["warnings"][0]


def test_cli_envs_and_addon_check_and_errors(tmp_path):
    from rqcli.cli import app

    runner = CliRunner()
    out = runner.invoke(app, ["envs", "--json"])
    assert out.exit_code == 0 and '"cartpole"' in out.output
    out = runner.invoke(
        app,
        ["addon", "check", str(REWARDS_DIR / "cartpole_center.yaml"), "--json", "--steps", "30"],
    )
    assert out.exit_code == 0 and '"mean"' in out.output


def _run_cli(*args):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "rqcli.cli", *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["addon", "check", "nope.yaml", "--task", "cartpole"], "not found"),
        (
            ["addon", "check", "rewards/cartpole_center.yaml", "--task", "nosuchtask"],
            "unknown task",
        ),
        (["addon", "check", "EVIL", "--task", "cartpole"], "only these functions"),
        (["addon", "check", "NAN", "--task", "cartpole"], "finite"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, args, message):
    evil = tmp_path / "evil.yaml"
    evil.write_text("expression: __import__('os').system('echo hacked')\n")
    nan = tmp_path / "nan.yaml"
    nan.write_text("expression: sqrt(-1.0 - abs(x))\n")
    args = [str(evil) if a == "EVIL" else str(nan) if a == "NAN" else a for a in args]
    proc = _run_cli(*args)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr and "hacked" not in proc.stdout
    assert len(proc.stderr.strip().splitlines()) == 1
