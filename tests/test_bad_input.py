"""The bad-input corpus: every command, every kind of file it reads, answered with exit 2 and
one line (``error: ...``) on stderr, nothing on stdout, no traceback, and no file in the
workspace created, changed or removed.

The commands run in-process through ``rqcli.cli.app.main`` (the entry point of ``rq``), in a
workspace holding real inputs to misuse: SB3 zips, an rq run directory with its records, add-on
files, a config file, a plain file to aim ``--out`` at.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from fixtures import assert_refused, corpus_workspace, save, td3_model

HUGE = "99999999999999999999"


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = corpus_workspace(tmp_path_factory.mktemp("corpus"))
    save(td3_model(), ws / "td3.zip")
    files = {
        "empty.zip": b"",
        "text.zip": b"not a zip at all\n",
        "file.txt": b"a plain file\n",
        "malformed.yaml": b"reward: [unclosed\n",
        "list.yaml": b"- 1\n- 2\n",
        "noreward.yaml": b"task: cartpole\n",
        "import.yaml": b"task: cartpole\nreward: __import__('os').system('true')\n",
        "string.yaml": b"task: cartpole\nreward: \"'%0999d' % 1\"\n",
        "unknown_name.yaml": b"task: cartpole\nreward: obs[0] + bogus\n",
        "wrongtask.yaml": b"task: nosuchtask\nreward: 0\n",
        "syntax.py": b"def reward(:\n",
        "noreward.py": b"x = 1\n",
        "config_bad.yaml": b"learning_rate: [\n",
        "config_list.yaml": b"- a\n",
        "addon.txt": b"reward: 0\n",
    }
    for name, data in files.items():
        (ws / name).write_bytes(data)
    (ws / "dir.zip").mkdir()
    return ws


A = "--addon"
CP = "rewards/cartpole_center.yaml"  # replaced by the repository's file below
MC = "rewards/mountaincar_no_negative.yaml"
C = ["--task", "cartpole"]
MCP = ["--task", "mountaincar", "--prior", "sac.zip"]
# (id, argv): every case must be refused with exit 2 and one line
CASES: list[tuple[str, list[str]]] = [
    # the CLI surface: usage errors
    ("unknown-command", ["bogus"]),
    ("unknown-option", ["eval", "prior.zip", "--bogus"]),
    ("missing-argument", ["eval"]),
    ("missing-option", ["customize", "prior.zip"]),
    ("int-not-a-number", ["train-prior", "--timesteps", "abc"]),
    ("float-not-a-number", ["plan", *C, "--prior", "prior.zip", "--alpha-hat", "x"]),
    ("addon-subcommand-missing-file", ["addon", "check"]),
    ("envs-extra-argument", ["envs", "extra"]),
    # seeds and counts, every command
    ("train-seed-negative", ["train-prior", "--seed", "-1", "--timesteps", "10"]),
    ("train-seed-huge", ["train-prior", "--seed", HUGE, "--timesteps", "10"]),
    ("train-timesteps-zero", ["train-prior", "--timesteps", "0"]),
    ("train-timesteps-negative", ["train-prior", "--timesteps", "-5"]),
    ("train-eval-episodes-negative", ["train-prior", "--timesteps", "10", "--eval-episodes", "-1"]),
    ("train-checkpoint-zero", ["train-prior", "--timesteps", "10", "--checkpoint-every", "0"]),
    ("train-demo-episodes-zero", ["train-prior", "--method", "bc", "--demo-episodes", "0"]),
    ("train-init-missing", ["train-prior", "--timesteps", "10", "--init-from", "nosuch.zip"]),
    ("train-init-not-a-zip", ["train-prior", "--timesteps", "10", "--init-from", "text.zip"]),
    ("train-init-other-algo", ["train-prior", "--timesteps", "10", "--init-from", "sac.zip"]),
    ("train-init-other-net", ["train-prior", "--timesteps", "10", "--init-from", "prior.zip"]),
    ("train-init-and-resume", ["train-prior", "--resume", "run", "--init-from", "prior.zip"]),
    ("train-init-with-bc", ["train-prior", "--method", "bc", "--init-from", "prior.zip"]),
    (
        "train-actor-lr-cold",
        [
            "train-prior",
            "--algo",
            "sac",
            "--task",
            "mountaincar",
            "--timesteps",
            "10",
            "--hp",
            "actor_lr_scale=0.5",
        ],
    ),
    ("train-actor-lr-zero", ["train-prior", "--timesteps", "10", "--hp", "actor_lr_scale=0"]),
    ("train-actor-lr-above-one", ["train-prior", "--timesteps", "10", "--hp", "actor_lr_scale=2"]),
    (
        "train-actor-ramp-negative",
        ["train-prior", "--timesteps", "10", "--hp", "actor_lr_ramp_steps=-1"],
    ),
    ("customize-actor-lr-dqn", ["customize", "prior.zip", A, CP, "--hp", "actor_lr_scale=0.5"]),
    ("eval-seed-negative", ["eval", "prior.zip", *C, "--seed", "-1"]),
    ("eval-seed-huge", ["eval", "prior.zip", *C, "--seed", HUGE]),
    ("eval-episodes-huge", ["eval", "prior.zip", *C, "--episodes", HUGE]),
    ("eval-episodes-zero", ["eval", "prior.zip", *C, "--episodes", "0"]),
    ("eval-n-envs-zero", ["eval", "prior.zip", *C, "--n-envs", "0"]),
    ("customize-seed-negative", ["customize", "prior.zip", A, CP, "--seed", "-1"]),
    ("customize-seed-huge", ["customize", "prior.zip", A, CP, "--seed", HUGE]),
    ("customize-timesteps-zero", ["customize", "prior.zip", A, CP, "--timesteps", "0"]),
    ("customize-eval-episodes", ["customize", "prior.zip", A, CP, "--eval-episodes", "-3"]),
    ("plan-seed-negative", ["plan", *C, "--prior", "prior.zip", "--seed", "-1"]),
    ("plan-episodes-zero", ["plan", *C, "--prior", "prior.zip", "--episodes", "0"]),
    ("plan-iterations-zero", ["plan", *C, "--prior", "prior.zip", "--iterations", "0"]),
    ("plan-horizon-zero", ["plan", *C, "--prior", "prior.zip", "--horizon", "0"]),
    ("plan-workers-zero", ["plan", *C, "--prior", "prior.zip", "--workers", "0"]),
    ("render-seed-negative", ["render", "prior.zip", *C, "--seed", "-1", "--out", "e.gif"]),
    ("render-episodes-zero", ["render", "prior.zip", *C, "--episodes", "0", "--out", "e.gif"]),
    ("render-every-zero", ["render", "prior.zip", *C, "--every", "0", "--out", "e.gif"]),
    ("render-fps-zero", ["render", "prior.zip", *C, "--fps", "0", "--out", "e.gif"]),
    ("render-bad-format", ["render", "prior.zip", *C, "--out", "e.avi"]),
    ("trajectories-seed", ["trajectories", "prior.zip", *C, "--seed", "-1", "--out", "t.png"]),
    ("compare-seeds-negative", ["compare", *C, "--prior", "prior.zip", "--seeds", "-1"]),
    ("compare-seeds-text", ["compare", *C, "--prior", "prior.zip", "--seeds", "a,b"]),
    ("compare-episodes-zero", ["compare", *C, "--prior", "prior.zip", "--episodes", "0"]),
    ("compare-unknown-method", ["compare", *C, "--prior", "prior.zip", "--methods", "magic"]),
    ("demo-timesteps-zero", ["demo", "--timesteps", "0", "--out", "demo"]),
    ("demo-seed-negative", ["demo", "--seed", "-1", "--out", "demo"]),
    ("demo-episodes-zero", ["demo", "--episodes", "0", "--out", "demo"]),
    ("demo-unknown-task", ["demo", "--task", "nosuchtask", "--out", "demo"]),
    ("sweep-seeds-negative", ["sweep", "prior.zip", *C, A, CP, "--seeds", "-2"]),
    ("sweep-grid-garbage", ["sweep", "prior.zip", *C, A, CP, "--omega-prime", "lots"]),
    ("sweep-grid-nan", ["sweep", "prior.zip", *C, A, CP, "--omega-prime", "nan"]),
    ("sweep-episodes-zero", ["sweep", "prior.zip", *C, A, CP, "--episodes", "0"]),
    ("demos-episodes-zero", ["demos", "prior.zip", *C, "--episodes", "0", "--out", "d"]),
    ("demos-seed-negative", ["demos", "prior.zip", *C, "--seed", "-1", "--out", "d"]),
    ("addon-check-steps-zero", ["addon", "check", CP, "--steps", "0"]),
    ("addon-check-seed", ["addon", "check", CP, "--seed", "-1"]),
    # settings that would produce garbage
    ("omega-nan", ["customize", "prior.zip", A, CP, "--omega-prime", "nan"]),
    ("omega-inf", ["customize", "prior.zip", A, CP, "--omega-prime", "inf"]),
    ("omega-huge", ["customize", "prior.zip", A, CP, "--omega-prime", "1e308"]),
    ("omega-negative", ["customize", "prior.zip", A, CP, "--omega-prime", "-1"]),
    ("omega-word", ["customize", "prior.zip", A, CP, "--omega-prime", "lots"]),
    ("alpha-hat-nan", ["customize", "prior.zip", A, CP, "--alpha-hat", "nan"]),
    ("alpha-hat-zero", ["customize", "prior.zip", A, CP, "--alpha-hat", "0"]),
    ("prior-temperature-nan", ["customize", "prior.zip", A, CP, "--prior-temperature", "nan"]),
    ("prior-temperature-zero", ["customize", "prior.zip", A, CP, "--prior-temperature", "0"]),
    ("prior-std-nan", ["customize", "sac.zip", A, MC, "--prior-std", "nan"]),
    ("compare-omega-nan", ["compare", *C, "--prior", "prior.zip", "--omega-prime", "nan"]),
    ("plan-omega-nan", ["plan", *C, "--prior", "prior.zip", "--omega-prime", "nan"]),
    ("hp-not-key-value", ["train-prior", "--timesteps", "10", "--hp", "learning_rate"]),
    ("hp-lr-text", ["train-prior", "--timesteps", "10", "--hp", "learning_rate=abc"]),
    ("hp-lr-negative", ["train-prior", "--timesteps", "10", "--hp", "learning_rate=-1"]),
    ("hp-unknown-key", ["train-prior", "--timesteps", "10", "--hp", "bogus_key=1"]),
    ("hp-device", ["train-prior", "--timesteps", "10", "--hp", "device=cuda"]),
    ("hp-normalize", ["train-prior", "--timesteps", "10", "--hp", "normalize=true"]),
    ("hp-policy-kwargs", ["train-prior", "--timesteps", "10", "--hp", "policy_kwargs=exec(1)"]),
    ("customize-hp-n-steps", ["customize", "prior.zip", A, CP, "--hp", "n_steps=3"]),
    ("customize-offset-nan", ["customize", "prior.zip", A, CP, "--hp", "addon_offset=nan"]),
    ("customize-offset-word", ["customize", "prior.zip", A, CP, "--hp", "addon_offset=big"]),
    ("customize-warmup-dqn", ["customize", "prior.zip", A, CP, "--hp", "critic_warmup_steps=9"]),
    ("customize-warmup-neg", ["customize", "sac.zip", A, MC, "--hp", "critic_warmup_steps=-1"]),
    ("customize-alpha-word", ["customize", "prior.zip", A, CP, "--alpha-hat", "tied"]),
    ("alpha-auto-init-nan", ["customize", "sac.zip", A, MC, "--alpha-hat", "auto_nan"]),
    ("alpha-auto-init-zero", ["customize", "sac.zip", A, MC, "--alpha-hat", "auto_0"]),
    ("alpha-auto-init-discrete", ["customize", "prior.zip", A, CP, "--alpha-hat", "auto_1"]),
    ("device-bogus", ["train-prior", "--timesteps", "10", "--device", "tpu"]),
    ("device-cuda-absent", ["train-prior", "--timesteps", "10", "--device", "cuda:7"]),
    ("customize-device-bogus", ["customize", "prior.zip", A, CP, "--device", "gpu0"]),
    ("unknown-algo", ["train-prior", "--algo", "magic", "--timesteps", "10"]),
    ("algo-misfit", ["train-prior", "--task", "mountaincar", "--algo", "dqn"]),
    ("unknown-task", ["train-prior", "--task", "nosuchtask", "--timesteps", "10"]),
    ("unknown-imitation-method", ["train-prior", "--method", "dagger"]),
    ("customize-unknown-task", ["customize", "prior.zip", A, CP, "--task", "nosuchtask"]),
    ("customize-task-mismatch", ["customize", "prior.zip", A, MC, "--task", "mountaincar"]),
    (
        "continuous-task-mcts",
        ["plan", "--task", "mountaincar", "--prior", "sac.zip", "--planner", "mcts"],
    ),
    ("mppi-discrete-task", ["plan", *C, "--prior", "prior.zip", "--planner", "mppi"]),
    ("mppi-unknown-planner", ["plan", *C, "--prior", "prior.zip", "--planner", "ilqr"]),
    ("mppi-samples-zero", ["plan", *MCP, "--samples", "0"]),
    ("mppi-horizon-zero", ["plan", *MCP, "--horizon", "0"]),
    ("mppi-lambda-nan", ["plan", *MCP, "--lambda", "nan"]),
    ("mppi-noise-negative", ["plan", *MCP, "--noise-std", "-0.1"]),
    ("mppi-omega-word", ["plan", *MCP, "--omega-prime", "lots"]),
    ("mppi-prior-without-log-pi", ["plan", "--task", "mountaincar", "--prior", "td3.zip"]),
    # model files
    ("model-missing", ["eval", "missing.zip", *C]),
    ("model-empty", ["eval", "empty.zip", *C]),
    ("model-not-a-zip", ["eval", "text.zip", *C]),
    ("model-a-directory-without-model", ["eval", "dir.zip", *C]),
    ("model-wrong-task", ["eval", "prior.zip", "--task", "mountaincar"]),
    ("prior-missing", ["customize", "missing.zip", A, CP]),
    ("prior-not-a-zip", ["customize", "text.zip", A, CP]),
    ("prior-load-best-and-final", ["customize", "run", A, CP, "--load-best", "--load-final"]),
    ("prior-checkpoint-absent", ["customize", "run", A, CP, "--load-checkpoint", "5"]),
    ("plan-prior-missing", ["plan", *C, "--prior", "missing.zip"]),
    ("compare-prior-not-a-zip", ["compare", *C, "--prior", "text.zip"]),
    ("sweep-prior-empty", ["sweep", "empty.zip", *C, A, CP]),
    ("demos-expert-missing", ["demos", "missing.zip", *C, "--out", "d"]),
    # add-on files
    ("addon-missing", ["customize", "prior.zip", A, "missing.yaml"]),
    ("addon-malformed-yaml", ["customize", "prior.zip", A, "malformed.yaml"]),
    ("addon-not-a-mapping", ["customize", "prior.zip", A, "list.yaml"]),
    ("addon-no-reward", ["customize", "prior.zip", A, "noreward.yaml"]),
    ("addon-import", ["customize", "prior.zip", A, "import.yaml"]),
    ("addon-string", ["customize", "prior.zip", A, "string.yaml"]),
    ("addon-unknown-name", ["customize", "prior.zip", A, "unknown_name.yaml"]),
    ("addon-unknown-task", ["customize", "prior.zip", A, "wrongtask.yaml"]),
    ("addon-python-syntax", ["customize", "prior.zip", A, "syntax.py"]),
    ("addon-python-no-reward", ["customize", "prior.zip", A, "noreward.py"]),
    ("addon-wrong-suffix", ["customize", "prior.zip", A, "addon.txt"]),
    ("addon-check-malformed", ["addon", "check", "malformed.yaml"]),
    ("addon-check-import", ["addon", "check", "import.yaml"]),
    ("eval-addon-missing", ["eval", "prior.zip", *C, A, "missing.yaml"]),
    ("plan-addon-malformed", ["plan", *C, "--prior", "prior.zip", A, "malformed.yaml"]),
    # config files
    ("config-missing", ["train-prior", "--timesteps", "10", "--config", "missing.yaml"]),
    ("config-malformed", ["train-prior", "--timesteps", "10", "--config", "config_bad.yaml"]),
    ("config-not-a-mapping", ["train-prior", "--timesteps", "10", "--config", "config_list.yaml"]),
    ("customize-config-bad", ["customize", "prior.zip", A, CP, "--config", "config_bad.yaml"]),
    # output places and other commands' records
    ("train-out-existing-run", ["train-prior", "--timesteps", "10", "--out", "run"]),
    ("train-out-a-file", ["train-prior", "--timesteps", "10", "--out", "file.txt"]),
    ("train-out-under-a-file", ["train-prior", "--timesteps", "10", "--out", "file.txt/x"]),
    ("customize-out-existing-run", ["customize", "prior.zip", A, CP, "--out", "run"]),
    ("customize-out-a-file", ["customize", "prior.zip", A, CP, "--out", "file.txt"]),
    ("eval-out-a-file", ["eval", "prior.zip", *C, "--episodes", "1", "--out", "file.txt"]),
    ("render-out-under-a-file", ["render", "prior.zip", *C, "--out", "file.txt/e.gif"]),
    ("compare-out-a-file", ["compare", *C, "--prior", "prior.zip", "--out", "file.txt"]),
    ("sweep-out-a-file", ["sweep", "prior.zip", *C, A, CP, "--out", "file.txt"]),
    ("demo-out-a-file", ["demo", "--timesteps", "10", "--out", "file.txt"]),
    ("resume-not-a-run", ["train-prior", "--resume", "dir.zip"]),
    ("resume-missing", ["train-prior", "--resume", "missing"]),
    ("resume-finished-run", ["train-prior", "--resume", "run"]),
    ("resume-extra-negative", ["train-prior", "--resume", "run", "--extra-timesteps", "-5"]),
    ("customize-resume-a-prior-run", ["customize", "prior.zip", A, CP, "--resume", "run"]),
    ("sweep-backend-unknown", ["sweep", "prior.zip", *C, A, CP, "--backend", "slurm"]),
]


def _repo_files(argv: list[str]) -> list[str]:
    """Shipped add-ons by their repository path (the workspace is the working directory)."""
    repo = Path(__file__).resolve().parents[1]
    return [str(repo / a) if a.startswith("rewards/") else a for a in argv]


def test_corpus_is_large_and_covers_every_command():
    import importlib

    import typer

    cli_app = importlib.import_module("rqcli.cli.app")
    assert len(CASES) >= 80 and len({name for name, _ in CASES}) == len(CASES)
    commands = set(typer.main.get_command(cli_app.app).commands)
    used = {argv[0] for _, argv in CASES}
    assert commands - used == set(), commands - used


@pytest.mark.parametrize("argv", [argv for _, argv in CASES], ids=[name for name, _ in CASES])
def test_bad_input_is_one_line_and_exit_2(argv, workspace, monkeypatch, capsys):
    assert_refused(_repo_files(argv), workspace, monkeypatch, capsys)


def test_envs_fits_80_columns():
    import subprocess

    proc = subprocess.run(
        [sys.executable, "-m", "rqcli", "envs"],
        capture_output=True,
        text=True,
        env={**os.environ, "COLUMNS": "80"},
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80
    assert "…" not in proc.stdout
    from rqcli.tasks import TASKS

    for name, task in TASKS.items():
        # each task name and env id whole, in one row of the table
        assert any(f"│ {name} " in line and task.env_id.split(" (")[0] in line for line in lines)


def test_shell_completion_completes_commands_and_options():
    import subprocess

    def complete(words: str, cword: int) -> list[str]:
        env = {**os.environ, "_RQ_COMPLETE": "complete_bash", "COMP_WORDS": words}
        env["COMP_CWORD"] = str(cword)
        proc = subprocess.run(
            [str(Path(sys.executable).parent / "rq")],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
        return proc.stdout.split()

    assert "train-prior" in complete("rq tr", 1)
    assert "--episodes" in complete("rq eval --epi", 2)
