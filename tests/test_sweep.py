"""``rq sweep`` end to end on a tiny budget: the grid, the front, reuse on a rerun, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rqcli.errors import RQError
from rqcli.sweep import parse_grid, sweep
from rqcli.sweep_report import build_front, front_markdown, knee_index, mean_interval

REPO = Path(__file__).resolve().parents[1]
ADDON = REPO / "rewards" / "cartpole_center.yaml"
HP = {"learning_starts": 50, "train_freq": 50, "policy_kwargs": "dict(net_arch=[16])"}


@pytest.fixture(scope="module")
def prior_run(tmp_path_factory):
    from rqcli.training import train_prior

    out = tmp_path_factory.mktemp("sweep") / "prior"
    return train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=400,
        out=out,
        eval_episodes=0,
        progress=False,
        hp={**HP, "learning_starts": 100, "eval_freq": 200},
    ).run_dir


def test_knee_and_intervals():
    # a front that bends at the third point: add-on rises, basic falls slowly then fast
    xs, ys = [0.0, 0.5, 0.8, 0.9, 1.0], [1.0, 0.98, 0.95, 0.5, 0.0]
    assert knee_index(xs, ys) == 2
    assert knee_index([0, 1], [1, 0]) is None and knee_index([0, 1, 2], [1, 1, 1]) is None
    stat = mean_interval([1.0, 2.0, 3.0])
    assert stat["mean"] == 2.0 and 1.0 <= stat["ci"][0] < 2.0 < stat["ci"][1] <= 3.0
    summary = {
        "basic_return": {"mean": 10.0},
        "addon_return": {"mean": -5.0},
        "length": {"mean": 50.0},
    }
    front = build_front(
        [{"omega_prime": 1.0, "alpha_hat": 1.0, "seed": s, "summary": summary} for s in (0, 1)],
        prior=summary,
    )
    assert front["points"][0]["addon_per_step"]["mean"] == pytest.approx(-0.1)
    assert front["prior"]["addon_per_step"] == pytest.approx(-0.1)


def test_grid_parsing():
    assert parse_grid("0.1x, 1x,0.05,prior") == ["0.1x", "1x", 0.05, "prior"]
    with pytest.raises(RQError, match="multiples of auto"):
        parse_grid("fast")
    with pytest.raises(RQError, match="empty item"):
        parse_grid(",")
    with pytest.raises(RQError, match="'1x' twice"):
        parse_grid("1x,1x")


def test_a_tiny_sweep_writes_the_front_and_reuses_finished_units(prior_run, tmp_path):
    out = tmp_path / "sweep"
    kw = dict(omega_primes="0.5x,2x", seeds=(0, 1), timesteps=100, episodes=3, out=out, hp=HP)
    front = sweep(prior_run, ADDON, **kw)
    assert [p["label"] for p in front["points"]] == ["0.5x", "2x"]
    w = [p["omega_prime"] for p in front["points"]]
    assert w[1] == pytest.approx(4 * w[0], rel=1e-4)  # multiples of one measured auto value
    assert w[0] == pytest.approx(0.5 * front["auto_omega_prime"], rel=1e-4)
    assert all(p["seeds"] == [0, 1] for p in front["points"])
    assert front["full"]["basic_return"]["n"] == 2 and front["prior"] is not None
    for name in ("front.md", "front.json", "front.png"):
        assert (out / name).stat().st_size > 0
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert runs == [
        "full_s0",
        "full_s1",
        "prior",
        "residual_w0_s0",
        "residual_w0_s1",
        "residual_w1_s0",
        "residual_w1_s1",
    ]
    # every unit trained with its own omega'
    cfg = json.loads((out / "runs" / "residual_w1_s0" / "eval.json").read_text())
    assert cfg["train"]["omega_prime"] == pytest.approx(w[1], rel=1e-4)
    # a rerun trains nothing: the models are not rewritten
    stamp = (out / "runs" / "residual_w0_s0" / "model.zip").stat().st_mtime_ns
    again = sweep(prior_run, ADDON, **kw)
    assert (out / "runs" / "residual_w0_s0" / "model.zip").stat().st_mtime_ns == stamp
    assert again["points"] == front["points"]
    # ... and a different budget into the same directory is refused, not overwritten
    with pytest.raises(RQError, match="trained with other settings"):
        sweep(prior_run, ADDON, **{**kw, "timesteps": 200})


def test_sweep_cli_bad_input_is_one_line(prior_run):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rqcli.cli",
            "sweep",
            str(prior_run),
            "--addon",
            str(ADDON),
            "--omega-prime",
            "0x",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "must be a finite number > 0" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_best_kept_is_the_most_addon_that_kept_the_task_in_every_seed():
    def summ(basic, success, addon):
        return {
            "basic_return": {"mean": basic},
            "success_rate": success,
            "addon_return": {"mean": addon},
            "length": {"mean": 100.0},
        }

    prior = summ(100.0, 1.0, -50.0)
    seeds = {  # omega' -> per-seed (basic, success, add-on)
        0.01: [(20.0, 0.3, 0.0), (99.0, 1.0, -5.0)],  # most add-on, one seed lost the task
        0.03: [(97.0, 0.98, -30.0), (96.0, 0.97, -32.0)],  # kept in both seeds
        0.1: [(99.0, 1.0, -45.0), (100.0, 1.0, -46.0)],  # kept, less add-on
        0.3: [(99.0, 1.0, -40.0), (90.0, 1.0, -40.0)],  # basic 10 % down in one seed
    }
    points = [
        {"omega_prime": w, "alpha_hat": w, "seed": s, "summary": summ(*v)}
        for w, runs in seeds.items()
        for s, v in enumerate(runs)
    ]
    front = build_front(points, prior=prior)
    assert front["best_kept"] == 0.03
    assert front["points"][0]["worst"] == {"basic_return": 20.0, "success": 0.3}
    text = front_markdown(front, "t", [])
    marked = [line for line in text.splitlines() if "(best, task kept)" in line]
    assert len(marked) == 1 and marked[0].startswith("| 0.03 ") and "within 5 points" in text
    # nothing kept: no pick, and the report says so
    lost = [p for p in points if p["omega_prime"] == 0.01]
    front = build_front(lost, prior=prior)
    assert front["best_kept"] is None
    assert "(none did)" in front_markdown(front, "t", [])
    assert build_front(points, prior=None)["best_kept"] is None
