import json
import os
import subprocess
import sys
from pathlib import Path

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


# ---- numbers only, read-only inputs, errors that name the file -----------------------------------
def _yaml(tmp_path, name, expression):
    f = tmp_path / name
    f.write_text(f"task: cartpole\nexpression: {expression}\n")
    return f


def test_string_formatting_in_yaml_is_refused_at_load(tmp_path):
    f = _yaml(tmp_path, "fmt.yaml", "\"'%0999999999d' % 1\"")
    with pytest.raises(AddonError) as err:
        load_addon(f, "cartpole")
    assert str(err.value) == (
        f"add-on {f}: string literals are not allowed (except as a key, e.g. info['lane']): "
        "an add-on expression computes numbers only"
    )


def test_yaml_output_arguments_are_refused_and_the_observation_is_unchanged(tmp_path):
    with pytest.raises(AddonError, match=r"clip\(x, low, high\) takes 3 arguments, got 4"):
        load_addon(_yaml(tmp_path, "out.yaml", "sum(clip(next_obs, 0, 0, next_obs))"), "cartpole")
    # the 3-argument form is accepted and leaves what the agent observes as it was
    clip = load_addon(_yaml(tmp_path, "clip.yaml", "sum(clip(next_obs, 0, 0))"), "cartpole")
    assert _observations(clip) == _observations(None)


def _observations(addon, steps=40):
    task = TASKS["cartpole"]
    env = make_env(task, addon, channel="total" if addon else "basic", monitor=False)
    obs, _ = env.reset(seed=3)
    seen = [obs.tolist()]
    for i in range(steps):
        obs, _, term, trunc, _ = env.step(i % 2)
        seen.append(obs.tolist())
        if term or trunc:
            obs, _ = env.reset(seed=4)
            seen.append(obs.tolist())
    return seen


def test_python_addons_get_read_only_copies(tmp_path):
    f = tmp_path / "writer.py"
    f.write_text(
        "TASK = 'cartpole'\n"
        "def addon_reward(obs, action, next_obs, info):\n"
        "    for a in [obs, next_obs] + [info[k] for k in info if k == 'arr']:\n"
        "        try:\n"
        "            a[0] = 99.0\n"
        "        except ValueError:\n"
        "            continue\n"
        "        raise RuntimeError('wrote into an input')\n"
        "    info['new'] = 1\n"
        "    return float(next_obs.flags.writeable)\n"
    )
    addon = load_addon(f, "cartpole")
    obs, nxt, info = np.zeros(4), np.ones(4), {"arr": np.zeros(2)}
    assert addon(obs, 0, nxt, info, {"x": 0.0}) == 0.0
    np.testing.assert_array_equal(obs, 0.0)
    np.testing.assert_array_equal(nxt, 1.0)
    assert set(info) == {"arr"} and info["arr"].flags.writeable
    assert _observations(addon) == _observations(None)


def test_yaml_runtime_errors_name_the_file(tmp_path):
    f = _yaml(tmp_path, "oob.yaml", "obs[10]")
    addon = load_addon(f, "cartpole")
    with pytest.raises(AddonError) as err:
        addon(np.zeros(4), 0, np.zeros(4), {}, {"x": 0.0})
    assert str(err.value).startswith(f"add-on {f}: evaluating 'obs[10]' failed: IndexError")


@pytest.mark.parametrize(
    ("body", "shown"),
    [
        ("return '3'", "returned '3' (str)"),
        ("return b'3'", "returned b'3' (bytes)"),
        (
            "import numpy as np\n    return np.array(['1.5'])",
            "returned array(['1.5'], dtype='<U3')",
        ),
        ("return 1 + 2j", "returned (1+2j) (complex)"),
        ("return None", "returned None (NoneType)"),
    ],
)
def test_python_returns_that_are_not_numbers_are_errors(tmp_path, body, shown):
    f = tmp_path / "text.py"
    f.write_text(f"def addon_reward(obs, action, next_obs, info):\n    {body}\n")
    with pytest.raises(AddonError) as err:
        load_addon(f, "cartpole")(np.zeros(4), 0, np.zeros(4), {}, {})
    assert str(err.value).startswith(f"add-on {f} {shown}")
    assert str(err.value).endswith("; it must return one finite number")


@pytest.mark.parametrize(("value", "expected"), [("True", 1.0), ("7", 7.0), ("[0.25]", 0.25)])
def test_python_numbers_are_accepted(tmp_path, value, expected):
    f = tmp_path / "num.py"
    f.write_text(f"def addon_reward(obs, action, next_obs, info):\n    return {value}\n")
    assert load_addon(f, "cartpole")(np.zeros(4), 0, np.zeros(4), {}, {}) == expected


def test_sys_exit_in_a_python_addon_is_an_error(tmp_path):
    at_call = tmp_path / "exit_call.py"
    at_call.write_text(
        "import sys\nTASK = 'cartpole'\n"
        "def addon_reward(obs, action, next_obs, info):\n    sys.exit(3)\n"
    )
    with pytest.raises(AddonError, match=r"exit_call.py raised SystemExit: 3$"):
        load_addon(at_call)(np.zeros(4), 0, np.zeros(4), {}, {})
    result = check_addon(at_call, "cartpole", steps=20)
    assert result["errors"] == [f"step 0: add-on {at_call} raised SystemExit: 3"]
    at_import = tmp_path / "exit_import.py"
    at_import.write_text("import sys\nsys.exit('bye')\n")
    with pytest.raises(
        AddonError, match=r"importing add-on .*exit_import.py failed: SystemExit: bye"
    ):
        load_addon(at_import, "cartpole")


# ---- add-ons by name, and the shipped add-ons in the wheel ----------------------------------------
def test_addons_by_name(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # no rewards/ here: names resolve in the shipped directory
    assert load_addon("cartpole_center").path == REWARDS_DIR / "cartpole_center.yaml"
    assert load_addon("cartpole_center.py").path == REWARDS_DIR / "cartpole_center.py"
    assert load_addon("cartpole_right", "cartpole").kind == "yaml"
    with pytest.raises(AddonError) as err:
        load_addon("cartpole_nowhere", "cartpole")
    assert "add-on file not found: cartpole_nowhere;" in str(err.value)
    assert "cartpole_center, cartpole_right" in str(err.value)
    # .yaml before .py; a name with only a .py is found too; a local file wins over a name
    import rqcli.addons as addons_mod

    shipped = tmp_path / "shipped"
    shipped.mkdir()
    (shipped / "both.py").write_text("def addon_reward(o, a, n, i):\n    return 1.0\n")
    (shipped / "both.yaml").write_text("expression: 2.0\n")
    (shipped / "only_py.py").write_text("def addon_reward(o, a, n, i):\n    return 3.0\n")
    monkeypatch.setattr(addons_mod, "REWARDS_DIR", shipped)
    assert load_addon("both").path == shipped / "both.yaml"
    assert load_addon("only_py").kind == "python"
    (tmp_path / "both.yaml").write_text("expression: 4.0\n")
    assert load_addon("both.yaml").path == Path("both.yaml")


def test_cli_addon_by_name_and_refused_formatting(tmp_path):
    fmt = _yaml(tmp_path, "fmt.yaml", "\"'%0999999999d' % 1\"")
    ok = subprocess.run(
        [sys.executable, "-m", "rqcli.cli", "addon", "check", "cartpole_center", "--steps", "20"]
        + ["--json"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["file"] == str(REWARDS_DIR / "cartpole_center.yaml")
    bad = _run_cli("addon", "check", str(fmt), "--task", "cartpole")
    assert bad.returncode == 2 and "string literals are not allowed" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_wheel_ships_the_addons_and_every_subpackage(tmp_path):
    """Build the wheel from a copy of the sources; an install from it finds add-ons by name."""
    import shutil
    import zipfile

    repo = Path(__file__).resolve().parents[1]
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(repo / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(repo / "rqcli", src / "rqcli", ignore=ignore)
    shutil.copytree(repo / "rewards", src / "rewards", ignore=ignore)
    shutil.copytree(repo / "priors", src / "priors", ignore=ignore)
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + [str(src), "-w", str(tmp_path / "whl")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=src,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = (tmp_path / "whl").glob("rqcli-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in (repo / "rewards").iterdir():
        if f.suffix in (".yaml", ".py"):
            assert f"rqcli/rewards/{f.name}" in names
    for f in (repo / "priors").glob("*/*"):
        assert f"rqcli/shipped_priors/{f.relative_to(repo / 'priors').as_posix()}" in names
    for f in (repo / "rqcli").rglob("*"):
        rel = f.relative_to(repo).as_posix()
        if f.suffix in (".py", ".yml") and "__pycache__" not in rel:
            assert rel in names, f"{rel} is not in the wheel: list its package in pyproject.toml"
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = (
        "from rqcli.addons import load_addon; from rqcli.tasks import get_task; "
        "print(load_addon('cartpole_center').path); print(get_task('cartpole').default_addon_path); "
        "from rqcli.sources import resolve_source; s = resolve_source('cartpole/soft-dqn'); "
        "print(s.zip); print(s.task)"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[0] == str(site / "rqcli" / "rewards" / "cartpole_center.yaml")
    assert Path(lines[1]).parent == site / "rqcli" / "rewards" and Path(lines[1]).is_file()
    # a shipped prior by name, from an installed rq, with its task read from its card
    assert lines[2] == str(site / "rqcli" / "shipped_priors" / "cartpole" / "soft-dqn.zip")
    assert lines[3] == "cartpole"
