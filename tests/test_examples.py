"""The examples/ scripts run as a user runs them, on a tiny budget (RQ_EXAMPLE_STEPS)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(script: str, *args, steps: int = 300):
    env = {**os.environ, "RQ_EXAMPLE_STEPS": str(steps), "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, str(REPO / "examples" / script), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        env=env,
    )


def test_the_python_addon_and_its_yaml_twin_agree():
    import numpy as np

    from rqcli.addons import load_addon

    py, yml = (
        load_addon(REPO / "examples" / f"stay_left.{ext}", "cartpole") for ext in ("py", "yaml")
    )
    for x in (-1.0, -0.5, 0.0, 0.7):
        obs = np.array([x, 0.0, 0.0, 0.0])
        features = {"x": x, "x_dot": 0.0, "theta": 0.0, "theta_dot": 0.0, "abs_x": abs(x)}
        assert py(obs, 0, obs, {}, features) == pytest.approx(yml(obs, 0, obs, {}, features))
        assert py(obs, 0, obs, {}, features) == pytest.approx(-max(x + 0.5, 0.0) / 2.4)


@pytest.mark.slow
def test_library_pipeline_and_sweep_examples(tmp_path):
    proc = _run("library_pipeline.py", tmp_path / "pipe")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "kept the task?" in proc.stdout and "customized: success" in proc.stdout
    proc = _run("sweep_front.py", tmp_path / "pipe" / "prior", tmp_path / "sweep", steps=100)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "sweep" / "front.png").stat().st_size > 0


@pytest.mark.slow
def test_plain_sb3_prior_example(tmp_path):
    proc = _run("plain_sb3_prior.py", tmp_path / "plain")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "customized: success" in proc.stdout
    assert (tmp_path / "plain" / "custom" / "model.zip").is_file()
