"""End-to-end CLI: the demo pipeline on a tiny budget, plan/render/trajectories, exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rqcli.demo import run_demo


def _rq(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "rqcli.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    result = run_demo("cartpole", out=out, timesteps=400, episodes=3, progress=False, gif_steps=20)
    return out, result


def test_demo_pipeline_writes_a_report(demo_dir):
    out, result = demo_dir
    report = (out / "report.md").read_text()
    assert "Residual-Q" in report and "Greedy" in report and "Prior" in report
    for name in (
        "trajectories.png",
        "customized.gif",
        "compare/results.json",
        "compare/curves.png",
    ):
        assert (out / name).stat().st_size > 0, name
    results = json.loads((out / "compare" / "results.json").read_text())
    assert set(results["results"]) == {"prior", "residual", "greedy"}
    assert results["settings"]["episodes"] == 3
    assert result["timings"]["total"] > 0


def test_demo_resumes_without_retraining(demo_dir):
    out, _ = demo_dir
    before = (out / "prior" / "model.zip").stat().st_mtime
    result = run_demo("cartpole", out=out, timesteps=400, episodes=3, progress=False, gif_steps=20)
    assert (out / "prior" / "model.zip").stat().st_mtime == before
    assert "prior" not in result["timings"]


def test_eval_json_and_out(demo_dir, tmp_path):
    out, _ = demo_dir
    model = out / "compare" / "runs" / "residual_0" / "model.zip"
    proc = _rq("eval", model, "--episodes", 4, "--json", "--out", tmp_path / "ev")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["episodes"] == 4 and {
        "basic_return",
        "addon_return",
        "abs_x",
        "success_rate",
    } <= set(summary)
    assert json.loads((tmp_path / "ev" / "metrics.json").read_text()) == summary
    assert len((tmp_path / "ev" / "episodes.csv").read_text().strip().splitlines()) == 5


def test_plan_render_trajectories(demo_dir, tmp_path):
    out, _ = demo_dir
    prior = out / "prior" / "model.zip"
    proc = _rq(
        "plan",
        "--task",
        "cartpole",
        "--prior",
        prior,
        "--iterations",
        4,
        "--horizon",
        2,
        "--episodes",
        2,
        "--max-steps",
        5,
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["episodes"] == 2 and summary["planner"]["iterations"] == 4
    assert summary["env_steps_per_decision"] > 0
    gif = tmp_path / "x.gif"
    assert (
        _rq("render", prior, "--out", gif, "--max-steps", 5).returncode == 0
        and gif.stat().st_size > 0
    )
    png = tmp_path / "t.png"
    proc = _rq(
        "trajectories",
        f"prior={prior}",
        f"custom={out / 'compare/runs/residual_0/model.zip'}",
        "--out",
        png,
        "--max-steps",
        20,
    )
    assert proc.returncode == 0, proc.stderr
    assert png.stat().st_size > 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["plan", "--task", "mountaincar", "--prior", "PRIOR", "--planner", "mcts"],
            "needs discrete actions",
        ),
        (["plan", "--task", "cartpole", "--prior", "PRIOR", "--iterations", "0"], "at least 1"),
        (["eval", "PRIOR", "--episodes", "0"], "--episodes must be an integer in [1, "),
        (["eval", "missing.zip"], "not found"),
        (
            ["compare", "--task", "cartpole", "--prior", "PRIOR", "--methods", "prior,magic"],
            "unknown method",
        ),
        (["compare", "--task", "cartpole", "--prior", "PRIOR", "--seeds", "a,b"], "--seeds"),
        (
            ["compare", "--task", "cartpole", "--prior", "PRIOR", "--checkpoint-every", "0"],
            "--checkpoint-every must be at least 1",
        ),
        (
            ["customize", "PRIOR", "--addon", "rewards/cartpole_center.yaml", "--omega-prime", "0"],
            "--omega-prime must be a number in [1e-08, 1e+06]",
        ),
        (
            [
                "customize",
                "PRIOR",
                "--addon",
                "rewards/cartpole_center.yaml",
                "--omega-prime",
                "nan",
            ],
            "--omega-prime must be a number in [1e-08, 1e+06]",
        ),
        (
            ["customize", "PRIOR", "--addon", "rewards/cartpole_center.yaml", "--alpha-hat", "inf"],
            "--alpha-hat must be a number in [1e-08, 1e+06]",
        ),
        (
            ["customize", "PRIOR", "--addon", "rewards/cartpole_center.yaml", "--omega-prime", "x"],
            "--omega-prime must be a number or 'auto' or 'prior'",
        ),
        (
            ["customize", "PRIOR", "--addon", "rewards/cartpole_center.yaml", "--alpha-hat", "x"],
            "--alpha-hat must be a number or 'auto' or 'omega'",
        ),
        (["train-prior", "--task", "nosuch"], "unknown task"),
        (["demo", "--task", "Pendulum-v1"], "no default add-on"),
    ],
)
def test_bad_input_exits_2(demo_dir, args, message):
    out, _ = demo_dir
    prior = str(out / "prior" / "model.zip")
    proc = _rq(*[prior if a == "PRIOR" else a for a in args])
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_customize_warns_when_the_addon_outweighs_the_prior(demo_dir, tmp_path):
    out, _ = demo_dir
    args = ["customize", out / "prior" / "model.zip", "--addon", "rewards/cartpole_center.yaml"]
    args += ["--timesteps", 64, "--eval-episodes", 0, "--out"]
    weak = _rq(*args, tmp_path / "weak", "--omega-prime", "0.0001")
    assert weak.returncode == 0, weak.stderr
    lines = weak.stderr.splitlines()
    warning = [s for s in lines if s.startswith("warning:") and "--eval-episodes 0" not in s]
    assert len(warning) == 1, weak.stderr
    assert "x the prior term: the policy may give up the task" in warning[0]
    assert "try --omega-prime auto (or larger)" in warning[0]
    fine = _rq(*args, tmp_path / "fine", "--omega-prime", "auto")
    assert fine.returncode == 0, fine.stderr
    assert [s for s in fine.stderr.splitlines() if "warning" in s] == [
        "warning: --eval-episodes 0: no final evaluation, so metrics.json has no returns and "
        "whether the task was kept is not checked"
    ]


def test_help_lists_every_command():
    proc = _rq("--help")
    listed = (
        "envs",
        "addon",
        "train-prior",
        "demos",
        "customize",
        "eval",
        "compare",
        "sweep",
        "plan",
        "render",
        "trajectories",
        "demo",
    )
    for cmd in listed:
        assert cmd in proc.stdout
    # and the README's command table documents each of them, with an example
    readme = Path(__file__).resolve().parents[1].joinpath("README.md").read_text()
    rows = [line for line in readme.splitlines() if line.startswith("| `rq ")]
    documented = {line.split("`")[1].split()[1] for line in rows}
    assert documented == set(listed)
    assert all(line.count("`") >= 4 for line in rows)  # the command and an example
