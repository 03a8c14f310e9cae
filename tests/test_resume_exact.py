"""An interrupted run, resumed, ends with the weights of the uninterrupted one (torch.equal):
the checkpoint keeps the random generators and rebuilds each env's episode in progress
(rqcli/resume_state.py)."""

from __future__ import annotations

import signal

import pytest
import torch as th
from fixtures import sac_model, save

from rqcli.checkpoints import SafeInterrupt, TrainingInterrupted
from rqcli.runs import read_curve
from rqcli.serialization import load_model
from rqcli.training import resume, train_prior

HP = ["policy_kwargs=dict(net_arch=[16, 16])", "learning_starts=100", "train_freq=50"]
HP += ["gradient_steps=10", "exploration_fraction=0.5"]


def _stop_at(monkeypatch, step: int) -> None:
    original = SafeInterrupt._on_step

    def on_step(self):
        if self.num_timesteps == step:
            self._handler(signal.SIGINT, None)
        return original(self)

    monkeypatch.setattr(SafeInterrupt, "_on_step", on_step)


def _same_weights(a, b) -> None:
    sa, sb = load_model(a).policy.state_dict(), load_model(b).policy.state_dict()
    assert sa.keys() == sb.keys()
    differ = [k for k in sa if not th.equal(sa[k], sb[k])]
    assert not differ, differ


def test_interrupted_prior_run_resumes_to_the_same_weights(tmp_path, monkeypatch):
    kw = dict(timesteps=900, checkpoint_every=100, eval_episodes=0, progress=False, hp=HP, seed=3)
    whole = train_prior("cartpole", "soft-dqn", out=tmp_path / "whole", **kw)
    _stop_at(monkeypatch, 330)  # inside an episode: the checkpoint at 350 has one in progress
    with pytest.raises(TrainingInterrupted):
        train_prior("cartpole", "soft-dqn", out=tmp_path / "cut", **kw)
    monkeypatch.undo()
    with _no_resume_warning():
        cut = resume(tmp_path / "cut", progress=False, eval_episodes=0)
    _same_weights(whole.model_path, cut.model_path)

    def curve(run):  # every episode's record but its wall-clock time
        return [
            {k: v for k, v in row.items() if k != "time_s"}
            for row in read_curve(run / "learning_curve.csv")
        ]

    assert curve(tmp_path / "whole") == curve(tmp_path / "cut")
    assert isinstance(curve(tmp_path / "cut")[0]["timesteps"], int)  # 11 stays 11, not 11.0


def test_interrupted_customization_resumes_to_the_same_weights(tmp_path, monkeypatch):
    from rqcli.customization import customize

    save(sac_model(), tmp_path / "sac.zip")
    addon = "rewards/mountaincar_no_negative.yaml"
    hp = ["learning_starts=100", "train_freq=50", "gradient_steps=5", "buffer_size=2000"]
    hp += ["policy_kwargs=dict(net_arch=[16, 16])"]
    kw = dict(task="mountaincar", timesteps=700, checkpoint_every=100, eval_episodes=0)
    kw.update(progress=False, hp=hp, seed=1)
    import pathlib

    addon = str(pathlib.Path(__file__).resolve().parents[1] / addon)
    whole = customize(tmp_path / "sac.zip", addon, out=tmp_path / "whole", **kw)
    _stop_at(monkeypatch, 420)
    with pytest.raises(TrainingInterrupted):
        customize(tmp_path / "sac.zip", addon, out=tmp_path / "cut", **kw)
    monkeypatch.undo()
    with _no_resume_warning():
        cut = resume(tmp_path / "cut", progress=False, eval_episodes=0)
    _same_weights(whole.model_path, cut.model_path)


def test_a_dqn_prior_resumes_exactly_with_two_envs(tmp_path, monkeypatch):
    kw = dict(timesteps=800, checkpoint_every=100, eval_episodes=0, progress=False, seed=0)
    kw["hp"] = [*HP, "n_envs=2"]
    whole = train_prior("cartpole", "dqn", out=tmp_path / "whole", **kw)
    _stop_at(monkeypatch, 420)
    with pytest.raises(TrainingInterrupted):
        train_prior("cartpole", "dqn", out=tmp_path / "cut", **kw)
    monkeypatch.undo()
    cut = resume(tmp_path / "cut", progress=False, eval_episodes=0)
    _same_weights(whole.model_path, cut.model_path)


class _no_resume_warning:
    """No 'resuming without ...' warning (the resume was exact by rq's own account)."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings(record=True)
        self.caught = self._ctx.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)
        assert not [w for w in self.caught if "resuming without" in str(w.message)]
        return False
