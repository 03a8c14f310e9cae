"""Run directories: one run per directory (the lock), no run written over, checkpoints as one unit,
resume that refuses what does not fit, a diverging run that stops, Ctrl-C and kill -9."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from fixtures import save, soft_dqn_model

import rqcli.run_dirs as run_dirs
from rqcli.checkpoints import SafeInterrupt, TrainingInterrupted
from rqcli.errors import RQError
from rqcli.io_utils import COMPLETE, atomic_dir, recover_dir
from rqcli.runs import (
    LOCK_NAME,
    check_out_dir,
    claim_run_dir,
    lock_holder,
    mark_started,
    new_run_dir,
    run_lock,
    write_run_files,
)
from rqcli.serialization import load_model
from rqcli.training import resume, train_prior

REPO = Path(__file__).resolve().parents[1]
HP = ["policy_kwargs=dict(net_arch=[16, 16])", "learning_starts=100", "train_freq=50"]
HP += ["gradient_steps=10"]
TINY = dict(eval_episodes=0, progress=False, hp=HP)


def _cli(*args):
    return [sys.executable, "-m", "rqcli.cli", *map(str, args)]


def _write_lock(run_dir: Path, **fields) -> Path:
    record = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.time(),
        "token": "t",
        "command": "rq train-prior --out x",
        **fields,
    }
    (run_dir / LOCK_NAME).write_text(json.dumps(record))
    return run_dir / LOCK_NAME


# ---- the lock ------------------------------------------------------------------------------------
def test_lock_file_names_its_process_and_is_reentrant(tmp_path):
    with run_lock(tmp_path, command=["rq", "train-prior", "--out", "x y"]):
        record = lock_holder(tmp_path)
        assert record["pid"] == os.getpid() and record["host"] == socket.gethostname()
        assert record["command"] == "rq train-prior --out 'x y'"
        with run_lock(tmp_path):  # the same process: shared
            assert lock_holder(tmp_path)["token"] == record["token"]
        assert (tmp_path / LOCK_NAME).exists()
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_second_live_run_is_refused_with_the_first_ones_pid_host_and_command(tmp_path):
    other = subprocess.Popen(["sleep", "30"])
    try:
        _write_lock(tmp_path, pid=other.pid, command="rq train-prior --out first")
        with pytest.raises(RQError) as err:
            with run_lock(tmp_path):
                pass
        text = str(err.value)
        assert text.startswith(f"{tmp_path} is in use by another run (pid {other.pid} on ")
        assert f"on {socket.gethostname()}, started " in text
        assert text.endswith(
            ": rq train-prior --out first); wait for it to finish or use another --out"
        )
        assert lock_holder(tmp_path)["pid"] == other.pid  # not touched
    finally:
        other.kill()
        other.wait()


def test_a_lock_from_another_host_is_refused_with_how_to_clear_it(tmp_path):
    lock = _write_lock(tmp_path, host="elsewhere", pid=1)
    with pytest.raises(RQError, match=f"if that run has ended, delete {lock}; wait"):
        with run_lock(tmp_path):
            pass


@pytest.mark.parametrize("case", ["dead pid", "reused pid"])
def test_a_stale_lock_is_taken_over_with_a_warning(tmp_path, case):
    if case == "dead pid":
        gone = subprocess.Popen(["true"])
        gone.wait()
        _write_lock(tmp_path, pid=gone.pid)
    else:  # our own pid, written long before this process started: a previous owner of the pid
        _write_lock(tmp_path, started=time.time() - 10**6)
    with pytest.warns(UserWarning, match=f"taking over the stale lock of {tmp_path}"):
        with run_lock(tmp_path):
            assert lock_holder(tmp_path)["token"] != "t"
    assert not (tmp_path / LOCK_NAME).exists()


# ---- claiming a directory for a new run ----------------------------------------------------------
def test_out_that_is_a_file_or_under_a_file_or_unwritable(tmp_path, monkeypatch):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(RQError) as err:
        check_out_dir(f)
    assert str(err.value) == f"--out {f} is a file, not a directory; choose a directory path"
    with pytest.raises(RQError) as err:
        check_out_dir(f / "run")
    assert (
        str(err.value) == f"--out {f / 'run'}: {f} is a file, not a directory; choose another path"
    )
    real_access = os.access
    monkeypatch.setattr(
        run_dirs.os, "access", lambda p, m: Path(p) != tmp_path and real_access(p, m)
    )
    with pytest.raises(RQError, match=f"--out {tmp_path / 'a'}: {tmp_path} is not writable"):
        with claim_run_dir(tmp_path / "a"):
            pass
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("record", ["config.yaml", "model.zip", "checkpoints"])
def test_a_directory_that_holds_a_run_is_refused(tmp_path, record):
    out = tmp_path / "run"
    out.mkdir()
    (out / record).mkdir() if record == "checkpoints" else (out / record).write_text("keep")
    message = f"{out} already holds a run; use --resume {out} or another --out"
    with pytest.raises(RQError) as err:
        with claim_run_dir(out):
            pass
    assert str(err.value) == message
    with pytest.raises(RQError) as err:  # also for callers that only write the run's files
        write_run_files(out, {"kind": "prior"}, ["rq"])
    assert str(err.value) == message
    assert sorted(os.listdir(out)) == [record]


def test_a_failed_set_up_leaves_nothing_behind(tmp_path):
    out = tmp_path / "runs" / "cartpole" / "run"
    with pytest.raises(RQError, match="bad hyperparameter"):
        with claim_run_dir(out) as run_dir:
            write_run_files(run_dir, {"kind": "prior"}, ["rq"])
            raise RQError("bad hyperparameter for soft-dqn")
    assert not (tmp_path / "runs").exists()  # the parents it made are gone too
    # an existing directory (a comparison unit): only what the block made is removed
    unit = tmp_path / "unit"
    unit.mkdir()
    (unit / "compare_train.json").write_text("{}")
    with pytest.raises(KeyboardInterrupt):
        with claim_run_dir(unit) as run_dir:
            write_run_files(run_dir, {"kind": "customized"}, ["rq"])
            raise KeyboardInterrupt
    assert os.listdir(unit) == ["compare_train.json"]
    # once training started, a failure keeps the directory (it holds logs / checkpoints)
    with pytest.raises(RQError):
        with claim_run_dir(unit) as run_dir:
            write_run_files(run_dir, {"kind": "customized"}, ["rq"])
            mark_started(run_dir)
            raise RQError("diverged")
    assert sorted(os.listdir(unit)) == [
        "command.txt",
        "compare_train.json",
        "config.yaml",
        "versions.txt",
    ]


def test_fresh_run_names_do_not_collide(tmp_path):
    with claim_run_dir(None, tmp_path, "cartpole", "soft-dqn", 0) as a:
        with claim_run_dir(None, tmp_path, "cartpole", "soft-dqn", 0) as b:
            assert (a.name, b.name) == ("soft-dqn_0", "soft-dqn_0_2")
            assert new_run_dir(tmp_path, "cartpole", "soft-dqn", 0).name == "soft-dqn_0_3"
    (tmp_path / "file").write_text("x")
    with pytest.raises(RQError, match=f"--out {tmp_path / 'file' / 'cartpole'}: .* is a file"):
        new_run_dir(tmp_path / "file", "cartpole", "soft-dqn", 0)


def test_bad_hp_leaves_no_directory(tmp_path):
    with pytest.raises(RQError, match="bad hyperparameter"):
        # how train_prior / customize wrap their set-up and training
        with claim_run_dir(None, tmp_path, "cartpole", "soft-dqn", 0) as run_dir:
            hp = ["no_such_option=1"]
            train_prior("cartpole", "soft-dqn", 10, out=run_dir, hp=hp, progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_two_runs_into_one_out(tmp_path):
    """The second run is refused while the first runs; the first's record describes its model."""
    out = tmp_path / "run"
    args = ["train-prior", "--timesteps", "1000", "--out", out, "--eval-episodes", "0", "--json"]
    argv = _cli(*args, *sum((["--hp", h] for h in HP), []))
    first = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while not (out / "config.yaml").exists() and time.time() < deadline:
            time.sleep(0.05)
        with pytest.raises(RQError) as err:
            train_prior("cartpole", "soft-dqn", timesteps=300, out=out, **TINY)
        assert str(err.value).startswith(f"{out} is in use by another run (pid {first.pid} on ")
        assert first.wait(timeout=120) == 0
    finally:
        first.kill()
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["timesteps"] == 1000 == load_model(out / "model.zip").num_timesteps
    assert "--timesteps 1000" in (out / "command.txt").read_text()
    assert not (out / LOCK_NAME).exists()


# ---- checkpoints as one directory ------------------------------------------------------------------
def test_atomic_dir_and_its_recovery(tmp_path):
    ckpt = tmp_path / "checkpoints"
    with atomic_dir(ckpt) as d:
        (d / "model.zip").write_text("1")
    assert (ckpt / "model.zip").read_text() == "1"
    with pytest.raises(ValueError), atomic_dir(ckpt) as d:
        (d / "model.zip").write_text("half")
        raise ValueError
    assert (ckpt / "model.zip").read_text() == "1" and sorted(os.listdir(tmp_path)) == [
        "checkpoints"
    ]
    # killed between the two renames: no checkpoints/, a complete .new and the .old
    new, old = tmp_path / ".checkpoints.new", tmp_path / ".checkpoints.old"
    new.mkdir()
    (new / "model.zip").write_text("2")
    (new / COMPLETE).touch()
    ckpt.rename(old)
    recover_dir(ckpt)
    assert (ckpt / "model.zip").read_text() == "2" and sorted(os.listdir(tmp_path)) == [
        "checkpoints"
    ]
    # killed while writing .new: it is dropped, the previous checkpoint stands
    new.mkdir()
    (new / "model.zip").write_text("partial")
    recover_dir(ckpt)
    assert (ckpt / "model.zip").read_text() == "2" and not new.exists()


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 300-step run checkpointed every 100 steps (its final checkpoint is at 300)."""
    out = tmp_path_factory.mktemp("finished") / "run"
    train_prior("cartpole", "soft-dqn", timesteps=300, out=out, checkpoint_every=100, **TINY)
    return out


def test_checkpoint_holds_the_rollouts_gradient_updates(finished):
    state = json.loads((finished / "checkpoints" / "state.json").read_text())
    assert state["num_timesteps"] == 300
    assert state["replay_buffer"] == {"pos": 300, "full": False, "buffer_size": 100000, "n_envs": 1}
    # train() ran after the rollouts ending at 150, 200, 250, 300 (learning_starts=100): 4 x 10
    assert load_model(finished / "checkpoints" / "model.zip")._n_updates == 40
    assert load_model(finished / "model.zip")._n_updates == 40


def test_resuming_a_finished_run_is_refused(finished):
    before = (finished / "model.zip").read_bytes()
    with pytest.raises(RQError) as err:
        resume(finished, progress=False)
    assert str(err.value) == (
        f"{finished} is finished (300 steps, model.zip); resuming would replace its model: "
        "extend it with extra timesteps, or start a new run with another --out"
    )
    assert (finished / "model.zip").read_bytes() == before


def test_extending_needs_a_checkpoint_of_the_final_model(tmp_path):
    out = tmp_path / "run"
    train_prior("cartpole", "soft-dqn", timesteps=300, out=out, checkpoint_every=200, **TINY)
    with pytest.raises(
        RQError,
        match=r"its last checkpoint \(step 200\) is older than its finished model \(step 300\)",
    ):
        resume(out, progress=False, extra_timesteps=100)


def test_a_resumed_run_continues_its_periodic_evaluations(tmp_path):
    """eval/evaluations.npz keeps the evaluations from before the resume, the schedule stays on
    the run's grid (multiples of eval_freq), and best_model.zip is replaced only by a better
    evaluation (SB3's EvalCallback alone: [400, 500], and the first new evaluation replaces it);
    metrics.json's train_wall_time_s counts the segments before the resume too."""
    out = tmp_path / "run"
    hp = [*HP, "eval_freq=100"]
    train_prior("cartpole", "soft-dqn", timesteps=300, out=out, checkpoint_every=100,
                eval_episodes=0, progress=False, hp=hp)  # fmt: skip
    npz = out / "eval" / "evaluations.npz"
    with np.load(npz, allow_pickle=False) as d:
        assert d["timesteps"].tolist() == [100, 200, 300]
        data = {k: d[k].copy() for k in d.files}
    data["results"][0] = 1e9  # a best no later evaluation can reach
    np.savez(npz, **data)
    best = (out / "best_model.zip").read_bytes()
    state_path = out / "checkpoints" / "state.json"
    state = json.loads(state_path.read_text())
    assert 0 < state["train_wall_time_s"] < 120  # the first segment's seconds
    state_path.write_text(json.dumps({**state, "train_wall_time_s": 1000.0}))  # as if 1000 s
    result = resume(out, progress=False, extra_timesteps=200, eval_episodes=0)
    # the run's training time over both segments, not only the resumed one's
    assert 1000.0 < result.metrics["train_wall_time_s"] < 1000.0 + 120
    with np.load(npz, allow_pickle=False) as d:
        assert d["timesteps"].tolist() == [100, 200, 300, 400, 500]
        np.testing.assert_array_equal(d["results"][:3], data["results"])
    assert (out / "best_model.zip").read_bytes() == best


@pytest.fixture
def interrupted_run(finished, tmp_path):
    """A copy of ``finished`` as if killed after its last checkpoint (no model.zip)."""
    import shutil

    out = tmp_path / "run"
    shutil.copytree(finished, out)
    (out / "model.zip").unlink()
    return out


def test_resume_refuses_a_checkpoint_whose_parts_disagree(interrupted_run):
    ckpt = interrupted_run / "checkpoints"
    state = json.loads((ckpt / "state.json").read_text())
    (ckpt / "state.json").write_text(json.dumps({**state, "num_timesteps": 200}))
    with pytest.raises(RQError) as err:
        resume(interrupted_run, progress=False)
    assert str(err.value).startswith(
        f"the checkpoint in {ckpt} is inconsistent: model.zip is at 300 steps, state.json records 200"
    )
    # written by the old, non-atomic checkpointer: a 300-step model with a 200-step buffer
    (ckpt / "state.json").write_text(json.dumps({"num_timesteps": 300}))
    with np.load(ckpt / "replay_buffer.npz", allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["_meta"][0] = 200
    arrays = {k: (v if k == "_meta" else v[:200]) for k, v in arrays.items()}
    np.savez(ckpt / "replay_buffer.npz", **arrays)
    with pytest.raises(RQError) as err:
        resume(interrupted_run, progress=False)
    assert (
        "model.zip is at 300 steps with 300 steps recorded, but replay_buffer.npz holds 200 steps"
        in str(err.value)
    )


@pytest.mark.filterwarnings("ignore::UserWarning")  # the prior-scale warning of a tiny prior
def test_resume_refuses_another_prior_or_addon(tmp_path):
    from rqcli.customization import customize

    addon = tmp_path / "center.yaml"
    addon.write_text("task: cartpole\nexpression: -abs(x) / 2.4\n")
    prior = save(soft_dqn_model(alpha=1.0), tmp_path / "prior.zip")
    other = save(soft_dqn_model(alpha=1.0, seed=1), tmp_path / "other.zip")
    out = tmp_path / "run"
    hp = {"learning_starts": 50, "train_freq": 50, "gradient_steps": 2}
    customize(prior, addon, task="cartpole", timesteps=100, out=out, eval_episodes=0,
              progress=False, hp=hp, checkpoint_every=100)  # fmt: skip
    (out / "model.zip").unlink()  # as if killed after the checkpoint
    with pytest.raises(RQError, match=f"{other} is not the prior of {out} \\({prior}, sha256 "):
        resume(out, progress=False, prior=other)
    with pytest.raises(
        RQError, match=r"cartpole_right.yaml \(-abs\(x - 1.0\) / 2.4\) is not the one"
    ):
        resume(out, progress=False, addon=REPO / "rewards" / "cartpole_right.yaml")
    addon.write_text("task: cartpole\nexpression: abs(x)\n")  # the recorded file changed since
    with pytest.raises(
        RQError, match=r"center.yaml \(abs\(x\)\) is not the one .* -abs\(x\) / 2.4\)"
    ):
        resume(out, progress=False)
    addon.write_text("task: cartpole\nexpression: -abs(x) / 2.4\n")
    assert resume(out, progress=False, prior=prior, addon=addon).metrics["timesteps"] == 100


# ---- divergence, Ctrl-C, kill -9 -------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore::UserWarning")  # the add-on outweighs the prior, on purpose
def test_a_diverging_run_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    # a learning rate that blows up is refused up front (hyperparameter ranges); what still
    # diverges is a reward far beyond float32: rewards that overflow the replay buffer
    from rqcli.customization import customize

    prior = save(soft_dqn_model(), tmp_path / "prior.zip")
    huge = tmp_path / "huge.yaml"
    huge.write_text("task: cartpole\nexpression: 3e38 * (2 + abs(x))\n")
    out = tmp_path / "run"
    hp = HP[:1] + ["learning_starts=600", "train_freq=50", "gradient_steps=5"]
    with pytest.raises(RQError) as err:
        customize(prior, huge, task="cartpole", timesteps=3000, out=out, checkpoint_every=500,
                  eval_episodes=0, progress=False, hp=hp, omega_prime=1.0)  # fmt: skip
    ckpt = out / "checkpoints"
    # the first gradient updates (after the rollout ending at 650) blow the loss up
    assert re.fullmatch(
        r"training diverged at step 650: train/loss \((nan|inf)\) is not finite; the last good "
        f"checkpoint is {re.escape(str(ckpt))} \\(step 500\\); lower the learning rate or "
        "rescale the reward",
        str(err.value),
    ), str(err.value)
    assert not (out / "model.zip").exists()
    good = load_model(ckpt / "model.zip")
    assert good.num_timesteps == 500
    assert all(np.isfinite(p.detach().numpy()).all() for p in good.policy.parameters())


def _stop_at(monkeypatch, step: int, presses: int) -> None:
    """Ctrl-C pressed ``presses`` times at training step ``step`` (the handler SIGINT calls)."""
    original = SafeInterrupt._on_step

    def on_step(self):
        if self.num_timesteps == step:
            for _ in range(presses):
                self._handler(signal.SIGINT, None)
        return original(self)

    monkeypatch.setattr(SafeInterrupt, "_on_step", on_step)


def test_ctrl_c_stops_after_the_rollout_saves_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "run"
    _stop_at(monkeypatch, 230, presses=1)
    with pytest.raises(TrainingInterrupted) as err:
        train_prior("cartpole", "soft-dqn", timesteps=600, out=out, **TINY)
    assert isinstance(err.value, KeyboardInterrupt)  # the CLI exits 130
    assert (
        str(err.value)
        == f"interrupted at 250 steps; checkpoint saved, continue with --resume {out}"
    )
    state = json.loads((out / "checkpoints" / "state.json").read_text())
    assert state["num_timesteps"] == 250 and state["replay_buffer"]["pos"] == 250
    assert load_model(out / "checkpoints" / "model.zip")._n_updates == 30  # after 150, 200, 250
    monkeypatch.undo()
    result = resume(out, progress=False)
    assert load_model(result.model_path)._n_updates == 100  # as if never interrupted: 10 x 10


def test_a_second_ctrl_c_stops_at_once_and_keeps_the_consistent_checkpoint(tmp_path, monkeypatch):
    out = tmp_path / "run"
    _stop_at(monkeypatch, 230, presses=2)
    with pytest.raises(TrainingInterrupted) as err:
        train_prior("cartpole", "soft-dqn", timesteps=600, out=out, checkpoint_every=100, **TINY)
    # stopped inside a step (the buffer one transition behind): the step-200 checkpoint stands
    assert str(err.value) == (
        f"interrupted at 230 steps; the checkpoint of step 200 is kept, continue with --resume {out}"
    )


def _wait_for_checkpoint(ckpt: Path, after: int, proc, timeout: float = 90.0) -> int:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            steps = json.loads((ckpt / "state.json").read_text())["num_timesteps"]
            if steps > after:
                return steps
        except (OSError, ValueError, KeyError):
            pass
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.01)
    raise AssertionError(f"no checkpoint after step {after} in {timeout} s")


@pytest.mark.slow
def test_kill_9_and_ctrl_c_then_resume_to_the_full_run(tmp_path):
    """SIGKILL at a few moments after a checkpoint appeared, then Ctrl-C (exit 130); each resume
    finds model and buffer of one save, and the finished run has every step and every gradient
    update (a checkpoint written before the rollout's train() lost one round per resume)."""
    out, ckpt = tmp_path / "run", tmp_path / "run" / "checkpoints"
    hps = sum((["--hp", h] for h in HP), [])
    first = _cli("train-prior", "--timesteps", 4000, "--checkpoint-every", 500, "--out", out)
    first += ["--eval-episodes", "0", "--json", *hps]
    again = _cli("train-prior", "--resume", out, "--eval-episodes", "0", "--json")
    quiet = dict(cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    last, stderr = 0, ""
    for argv, delay in ((first, 0.0), (again, 0.05), (again, 0.3)):
        proc = subprocess.Popen(argv, **quiet)
        last = _wait_for_checkpoint(ckpt, last, proc)
        time.sleep(delay)
        proc.kill()
        stderr += proc.communicate()[1]
        last = json.loads((ckpt / "state.json").read_text())["num_timesteps"]
    assert "taking over the stale lock" in stderr  # each kill -9 left its lock behind
    proc = subprocess.Popen(again, **quiet)
    last = _wait_for_checkpoint(ckpt, last, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "stopping after this rollout" in err, err
    state = json.loads((ckpt / "state.json").read_text())  # saved on the way out
    assert state["num_timesteps"] > last and state["replay_buffer"]["pos"] == state["num_timesteps"]
    result = resume(out, progress=False)
    model = load_model(result.model_path)
    assert model.num_timesteps == 4000 == result.metrics["timesteps"]
    assert model._n_updates == 10 * len(range(150, 4001, 50))  # not one round lost per resume
    state = json.loads((ckpt / "state.json").read_text())
    assert state["replay_buffer"]["pos"] == state["num_timesteps"] <= 4000
    assert not [n for n in os.listdir(out) if n.startswith(".")]  # no lock, no half checkpoint
