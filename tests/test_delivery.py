"""A customization delivers the best evaluated checkpoint that kept the task, else the prior
itself (rqcli/delivery.py); selection episodes are disjoint from the final evaluation's."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch as th

from rqcli.customization import customize
from rqcli.delivery import LAST, SELECT_SEED, SELECTION_FILE, Tolerance
from rqcli.evaluation import EVAL_SEED
from rqcli.serialization import load_model

REPO = Path(__file__).resolve().parents[1]
PRIOR = REPO / "priors" / "cartpole" / "soft-dqn.zip"
ADDON = REPO / "rewards" / "cartpole_center.yaml"
HP = ["learning_starts=200", "train_freq=50", "gradient_steps=5", "buffer_size=5000"]


def test_tolerance_is_the_kept_the_task_rule():
    tol = Tolerance()
    prior = {"success": 1.0, "basic_return": 400.0}
    assert tol.kept(prior, {"success": 0.98, "basic_return": 380.0})
    assert not tol.kept(prior, {"success": 0.97, "basic_return": 400.0})  # 3 points down
    assert not tol.kept(prior, {"success": 1.0, "basic_return": 379.0})  # below 95 %
    negative = {"success": None, "basic_return": -10.0}  # parking-like: higher is better
    assert tol.kept(negative, {"success": None, "basic_return": -10.4})
    assert not tol.kept(negative, {"success": None, "basic_return": -10.6})


def test_the_delivered_model_is_the_best_kept_checkpoint(tmp_path):
    result = customize(PRIOR, ADDON, timesteps=1200, out=tmp_path / "run", eval_episodes=3,
                       progress=False, hp=HP, select_points=4, select_episodes=3)  # fmt: skip
    run = result.run_dir
    state = json.loads((run / SELECTION_FILE).read_text())
    assert state["seed"] == SELECT_SEED != EVAL_SEED  # the final episodes never choose
    assert [r["timesteps"] for r in state["rows"]][:4] == [300, 600, 900, 1200]
    kept = [r for r in state["rows"] if r["kept"]]
    assert kept, state["rows"]  # the shipped prior's residual keeps the task at this budget
    best = max(kept, key=lambda r: r["addon_return"])
    assert state["best"] == best
    delivered = result.metrics["delivered"]
    assert delivered["kind"] == "checkpoint" and delivered["timesteps"] == best["timesteps"]
    model, last = load_model(run / "model.zip"), load_model(run / LAST)
    assert model.num_timesteps == best["timesteps"] and last.num_timesteps >= 1200
    if best["timesteps"] != last.num_timesteps:
        sa, sb = model.policy.state_dict(), last.policy.state_dict()
        assert any(not th.equal(sa[k], sb[k]) for k in sa)
    assert result.metrics["eval"]["episodes"] == 3  # the final evaluation is of model.zip
    assert "selection_to_final" in delivered and result.metrics["selection_wall_s"] > 0


def test_no_kept_checkpoint_delivers_the_prior_and_exits_3(tmp_path):
    """With a tolerance nothing can meet (basic return above 2x the prior's), the run delivers
    the prior itself, says so in one line, and the CLI exits with 3."""
    env_code = (
        "import rqcli.delivery as d; d.Tolerance.__init__.__defaults__ = (0.0, 2.0); "
        "from rqcli.cli.app import main; main()"
    )
    cmd = [sys.executable, "-c", env_code, "customize", str(PRIOR), "--addon", str(ADDON)]
    cmd += ["--timesteps", "600", "--select-points", "2", "--eval-episodes", "2", "--out"]
    cmd += [str(tmp_path / "run"), *sum((["--hp", h] for h in HP), [])]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert re.search(r"delivered: the prior itself; none of the \d+ evaluations kept", proc.stdout)
    run = tmp_path / "run"
    assert (run / "model.zip").read_bytes() == PRIOR.read_bytes()
    assert (run / LAST).is_file()
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["delivered"]["kind"] == "prior"


def test_select_points_zero_delivers_the_last_weights(tmp_path):
    result = customize(PRIOR, ADDON, timesteps=400, out=tmp_path / "run", eval_episodes=0,
                       progress=False, hp=HP, select_points=0)  # fmt: skip
    assert not (result.run_dir / LAST).exists() and "delivered" not in result.metrics
    assert load_model(result.model_path).num_timesteps >= 400


@pytest.mark.parametrize("points", [-1])
def test_select_points_must_be_a_count(points, tmp_path):
    from rqcli.errors import RQError

    with pytest.raises(RQError, match="--select-points"):
        customize(PRIOR, ADDON, timesteps=100, out=tmp_path / "r", select_points=points)
