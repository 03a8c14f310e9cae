"""rq compare: every method on the same episodes, results.json/md, plots, resume, bad input."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

import rqcli.customization as customize_mod
import rqcli.evaluation as evaluation_mod
import rqcli.planning as planning_mod
from rqcli.comparison import (
    EVAL_SEED,
    METHOD_LABELS,
    METHODS,
    aggregate,
    compare,
    iqm_intervals,
    results_markdown,
)
from rqcli.errors import RQError

ADDON = Path(__file__).resolve().parents[1] / "rewards" / "cartpole_center.yaml"
HP = {"learning_starts": 50, "train_freq": 16, "gradient_steps": 4}
TRAINED = ("residual", "greedy", "kl-reward", "likelihood-reward", "full")
MCTS = {"iterations": 3, "horizon": 2, "max_steps": 10}
SEEDS = (0, 1)


def _run(prior, out, **kw):
    args = dict(
        methods=METHODS,
        timesteps=256,
        seeds=SEEDS,
        episodes=3,
        out=out,
        hp=HP,
        mcts_kwargs=MCTS,
        mcts_episodes=2,
    )
    args.update(kw)
    return compare("cartpole", prior, ADDON, **args)


@pytest.fixture(scope="module")
def prior_zip(tmp_path_factory):
    from rqcli.training import train_prior

    out = tmp_path_factory.mktemp("prior") / "soft_dqn"
    result = train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=300,
        out=out,
        eval_episodes=0,
        progress=False,
        hp={"learning_starts": 50},
    )
    return result.model_path


@pytest.fixture(scope="module")
def full(prior_zip, tmp_path_factory):
    """Every method, two seeds, three episodes; the progress callback's calls."""
    out = tmp_path_factory.mktemp("compare") / "cmp"
    calls = []
    result = _run(
        prior_zip, out, progress=lambda done, total, what: calls.append((done, total, what))
    )
    return out, result, calls


def _eval(out: Path, unit: str) -> dict:
    return json.loads((out / "runs" / unit / "eval.json").read_text())


def _units():
    return ["prior", "mcts", *(f"{m}_{s}" for m in TRAINED for s in SEEDS)]


def test_every_method_has_a_row(full):
    out, result, _ = full
    md = (out / "results.md").read_text()
    assert md == results_markdown(result)
    for m in METHODS:
        assert f"| {result['results'][m]['label']} |" in md
        assert result["results"][m]["label"].startswith(METHOD_LABELS[m])
    header = next(line for line in md.splitlines() if line.startswith("| Method"))
    for col in ("Success rate", "Basic return", "abs_x ↓", "Add-on return", "Total return"):
        assert col in header
    assert "**" in md  # the best value of some column is bold
    assert "Interquartile" not in md  # two seeds: no IQM section
    assert result["iqm"] is None


def test_results_json_matches_eval_json(full):
    out, result, _ = full
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["methods"] == list(METHODS)
    assert set(on_disk["files"]) == {"results_json", "results_md", "bars", "curves", "scatter"}
    assert on_disk["settings"]["eval_seed"] == EVAL_SEED and on_disk["settings"]["episodes"] == 3
    assert (
        on_disk["settings"]["mcts"]["iterations"] == 3
        and on_disk["settings"]["mcts"]["horizon"] == 2
    )
    keys = {"success_rate", "basic_return", "addon_return", "total_return", "abs_x"}
    for m in TRAINED:
        entry = on_disk["results"][m]
        assert entry["kind"] == "trained"
        assert [p["seed"] for p in entry["per_seed"]] == list(SEEDS)
        evals = [_eval(out, f"{m}_{s}") for s in SEEDS]
        for p, ev in zip(entry["per_seed"], evals, strict=True):
            assert p["summary"] == ev["summary"]
            assert ev["train"]["timesteps"] == 256 and ev["train"]["algo"]
        assert keys <= set(entry["aggregate"])
        for key in ("basic_return", "addon_return", "abs_x"):
            means = [ev["summary"][key]["mean"] for ev in evals]
            agg = entry["aggregate"][key]
            assert agg["std_over"] == "seeds" and agg["n"] == 2
            assert agg["mean"] == pytest.approx(np.mean(means))
            assert agg["std"] == pytest.approx(np.std(means, ddof=1))
        rates = [ev["summary"]["success_rate"] for ev in evals]
        assert entry["aggregate"]["success_rate"]["mean"] == pytest.approx(np.mean(rates))
    prior = on_disk["results"]["prior"]
    assert prior["kind"] == "prior" and len(prior["per_seed"]) == 1
    ev = _eval(out, "prior")
    assert prior["aggregate"]["basic_return"]["std_over"] == "episodes"
    assert prior["aggregate"]["basic_return"]["std"] == pytest.approx(
        ev["summary"]["basic_return"]["std"]
    )
    mcts = on_disk["results"]["mcts"]
    assert mcts["kind"] == "planner" and mcts["per_seed"][0]["summary"]["episodes"] == 2


def test_same_episodes_for_every_method(full):
    out, _, _ = full
    seeds = {u: [r["seed"] for r in _eval(out, u)["episodes"]] for u in _units()}
    expected = [EVAL_SEED + i for i in range(3)]
    for unit, s in seeds.items():
        assert s == (expected[:2] if unit == "mcts" else expected), unit
    assert all(e["length"] <= MCTS["max_steps"] for e in _eval(out, "mcts")["episodes"])


def test_plots_are_png(full):
    out, result, _ = full
    for name in ("bars", "curves", "scatter"):
        path = out / f"{name}.png"
        assert Path(result["files"][name]) == path
        data = path.read_bytes()
        assert len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_progress_reports_units(full):
    _, _, calls = full
    total = 1 + len(TRAINED) * len(SEEDS) + 1
    assert calls and all(t == total for _, t, _ in calls)
    assert calls[-1][0] == total
    assert [d for d, _, _ in calls] == sorted(d for d, _, _ in calls)
    text = " ".join(w for _, _, w in calls)
    assert (
        "Residual-Q seed 1: training" in text and "evaluating" in text and "Residual MCTS" in text
    )


def test_rerun_skips_finished_work(full, tmp_path, monkeypatch):
    out = tmp_path / "cmp"
    shutil.copytree(full[0], out)

    def boom(*a, **k):
        raise AssertionError("finished work was redone")

    monkeypatch.setattr(customize_mod, "customize", boom)
    monkeypatch.setattr(evaluation_mod, "evaluate", boom)
    monkeypatch.setattr(planning_mod, "plan_episodes", boom)
    calls = []
    again = _run(full[1]["settings"]["prior"], out, progress=lambda *c: calls.append(c))
    for m in METHODS:
        assert again["results"][m]["aggregate"] == full[1]["results"][m]["aggregate"]
    assert all(total == 0 for _, total, _ in calls)


def test_resume_evaluates_or_retrains(full, tmp_path, monkeypatch):
    out = tmp_path / "cmp"
    shutil.copytree(full[0], out)
    runs = out / "runs"
    (runs / "residual_1" / "eval.json").unlink()  # trained, not evaluated: only evaluated
    (runs / "greedy_1" / "eval.json").unlink()  # interrupted training: deleted and retrained
    (runs / "greedy_1" / "model.zip").unlink()
    (runs / "greedy_1" / "stale.txt").write_text("from the interrupted run")
    real = customize_mod.customize
    trained = []

    def counting(*a, **k):
        trained.append((k["method"], k["seed"]))
        assert k["timesteps"] == 256 and k["hp"] == HP and k["eval_episodes"] == 0
        return real(*a, **k)

    monkeypatch.setattr(customize_mod, "customize", counting)
    result = _run(full[1]["settings"]["prior"], out)
    assert trained == [("greedy", 1)]
    assert not (runs / "greedy_1" / "stale.txt").exists()
    assert _eval(out, "residual_1")["summary"] == _eval(full[0], "residual_1")["summary"]
    assert (runs / "greedy_1" / "eval.json").exists()
    assert (
        result["results"]["greedy"]["per_seed"][1]["summary"] == _eval(out, "greedy_1")["summary"]
    )

    # other evaluation settings: the trained models are re-evaluated, never retrained
    monkeypatch.setattr(customize_mod, "customize", lambda *a, **k: pytest.fail("retrained"))
    more = _run(
        full[1]["settings"]["prior"], out, episodes=4, methods=("prior", "residual"), plots=False
    )
    assert more["results"]["residual"]["per_seed"][0]["summary"]["episodes"] == 4
    assert _eval(out, "residual_0")["summary"]["episodes"] == 4

    # other training settings for an existing run dir: an error, nothing deleted
    with pytest.raises(RQError, match="timesteps"):
        _run(full[1]["settings"]["prior"], out, timesteps=300, methods=("residual",))
    assert (runs / "residual_0" / "model.zip").exists()


def test_interrupted_compare_keeps_finished_results(prior_zip, tmp_path, monkeypatch):
    out = tmp_path / "cmp"
    real = customize_mod.customize
    calls = []

    def interrupted_second(*a, **k):
        calls.append(k["method"])
        if len(calls) == 2:
            raise RQError("interrupted at 10 steps; checkpoint saved, continue with --resume x")
        return real(*a, **k)

    monkeypatch.setattr(customize_mod, "customize", interrupted_second)
    with pytest.raises(RQError, match="run the same command again"):
        _run(prior_zip, out, methods=("prior", "residual", "greedy"), seeds=(0,))
    assert (out / "runs" / "prior" / "eval.json").exists()
    assert (out / "runs" / "residual_0" / "eval.json").exists()
    partial = json.loads((out / "results.json").read_text())
    assert (
        partial["results"]["residual"]["per_seed"] and not partial["results"]["greedy"]["per_seed"]
    )
    assert "Not finished yet" in (out / "results.md").read_text()

    monkeypatch.setattr(
        customize_mod, "customize", lambda *a, **k: (calls.append(k["method"]), real(*a, **k))[1]
    )
    result = _run(prior_zip, out, methods=("prior", "residual", "greedy"), seeds=(0,))
    assert calls == ["residual", "greedy", "greedy"]
    assert result["results"]["greedy"]["per_seed"][0]["summary"]["episodes"] == 3


def test_interrupted_training_continues_from_its_checkpoint(prior_zip, tmp_path, monkeypatch):
    import rqcli.training as training_mod
    from rqcli.serialization import load_model

    out = tmp_path / "cmp"
    kw = dict(methods=("residual",), seeds=(0,), checkpoint_every=100, plots=False)
    _run(prior_zip, out, **kw)
    run = out / "runs" / "residual_0"
    ckpt = json.loads((run / "checkpoints" / "state.json").read_text())["num_timesteps"]
    assert 0 < ckpt < 256
    # as if killed after that checkpoint: no final model, no evaluation
    (run / "model.zip").unlink()
    (run / "eval.json").unlink()
    resumed = []
    real_resume = training_mod.resume
    monkeypatch.setattr(customize_mod, "customize", lambda *a, **k: pytest.fail("started over"))
    monkeypatch.setattr(
        training_mod,
        "resume",
        lambda *a, **k: (resumed.append(Path(a[0])), real_resume(*a, **k))[1],
    )
    result = _run(prior_zip, out, **kw)
    assert resumed == [run]
    assert load_model(run / "model.zip").num_timesteps >= 256
    assert result["results"]["residual"]["per_seed"][0]["summary"]["episodes"] == 3


def test_rich_progress(prior_zip, tmp_path):
    from rich.console import Console
    from rich.progress import Progress

    console = Console(file=open(tmp_path / "progress.txt", "w"), force_terminal=False, width=120)
    with Progress(console=console) as progress:
        _run(prior_zip, tmp_path / "cmp", methods=("prior",), progress=progress, plots=False)
        task = progress.tasks[0]
        assert task.total == 1 and task.completed == 1 and "done" in task.description


def test_bad_input(prior_zip, tmp_path, monkeypatch):
    monkeypatch.setattr(customize_mod, "customize", lambda *a, **k: pytest.fail("trained"))
    out = tmp_path / "never"
    with pytest.raises(RQError, match="unknown method 'resid'.*residual.*greedy.*kl-reward.*mcts"):
        _run(prior_zip, out, methods=("prior", "resid"))
    for episodes in (0, -3, 1.5):
        with pytest.raises(RQError, match="--episodes"):
            _run(prior_zip, out, episodes=episodes)
    with pytest.raises(RQError, match="seeds"):
        _run(prior_zip, out, seeds=(-1,))
    with pytest.raises(RQError, match="unknown MCTS settings"):
        _run(prior_zip, out, mcts_kwargs={"iters": 3})
    with pytest.raises(RQError, match="mcts.*discrete actions"):
        compare("mountaincar", prior_zip, None, methods=("prior", "mcts"), out=out)
    with pytest.raises(RQError, match="prior not found"):
        _run(tmp_path / "missing.zip", out)
    # a plain DQN has no log pi without a temperature: load_prior's error, before any training
    from stable_baselines3 import DQN

    DQN("MlpPolicy", "CartPole-v1", buffer_size=1000, device="cpu").save(tmp_path / "dqn.zip")
    with pytest.raises(RQError, match="prior-temperature"):
        _run(tmp_path / "dqn.zip", out)
    assert not out.exists()


def test_mcts_omega_prime_prior(prior_zip, tmp_path, monkeypatch):
    """``--omega-prime prior`` with mcts: the soft-DQN prior's alpha; a PPO prior: an RQError."""
    from fixtures import onpolicy_model, save

    from rqcli.serialization import load_prior

    seen = []
    real = planning_mod.plan_episodes

    def spy(*a, settings=None, **k):
        seen.append(settings)
        return real(*a, settings=settings, **k)

    monkeypatch.setattr(planning_mod, "plan_episodes", spy)
    tiny = dict(
        methods=("mcts",),
        omega_prime="prior",
        episodes=1,
        mcts_episodes=1,
        mcts_kwargs={"iterations": 2, "horizon": 1, "max_steps": 3, "naive": True},
        plots=False,
    )
    result = _run(prior_zip, tmp_path / "cmp", **tiny)
    alpha = load_prior(prior_zip).entropy_temperature()
    assert result["settings"]["mcts"]["omega_prime"] == pytest.approx(alpha)
    assert seen[0].omega_prime == pytest.approx(alpha) and seen[0].strategy == "replay"
    assert result["results"]["mcts"]["per_seed"][0]["summary"]["episodes"] == 1

    ppo = save(onpolicy_model("ppo"), tmp_path / "ppo.zip")
    with pytest.raises(RQError, match="omega-prime prior needs a prior"):
        _run(ppo, tmp_path / "never", **tiny)
    assert not (tmp_path / "never").exists()


def test_aggregate_and_iqm():
    summaries = [
        {"success_rate": 1.0, "basic_return": {"mean": 1.0, "std": 0.5}},
        {"success_rate": 0.5, "basic_return": {"mean": 3.0, "std": 0.1}},
    ]
    agg = aggregate(summaries, ["success_rate", "basic_return", "abs_x"])
    assert agg["basic_return"] == {
        "mean": 2.0,
        "std": pytest.approx(math.sqrt(2.0)),
        "n": 2,
        "std_over": "seeds",
        "values": [1.0, 3.0],
    }
    assert agg["success_rate"]["mean"] == 0.75 and agg["abs_x"]["mean"] is None
    one = aggregate(summaries[1:], ["success_rate", "basic_return"])
    assert one["basic_return"]["std"] == 0.1 and one["basic_return"]["std_over"] == "episodes"
    assert one["success_rate"]["std"] == pytest.approx(0.5)  # sqrt(p (1 - p)) over episodes

    scores = {"a": [1.0, 2.0, 3.0, 100.0], "b": [5.0, 5.0, 5.0]}
    est = iqm_intervals(scores, reps=500)
    assert est["backend"] in ("rliable", "numpy")
    assert est["methods"]["a"]["iqm"] == pytest.approx(2.5)  # 25 % trimmed: mean of 2, 3
    lo, hi = est["methods"]["a"]["ci"]
    assert 1.0 <= lo <= 2.5 <= hi <= 100.0
    assert est["methods"]["b"] == {"iqm": 5.0, "ci": [5.0, 5.0], "n": 3}
