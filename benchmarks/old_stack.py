"""Priors saved by an older stack (SB3 2.0 / gymnasium 0.28), opened and customized by rq.

    .venv/bin/python benchmarks/old_stack.py [--venv /tmp/rq-old-stack] [--episodes 200]

1. Builds a second virtualenv with stable-baselines3 2.0.0, gymnasium 0.28.1 and numpy 1.x (CPU
   torch from the local wheel, as scripts/setup.sh does) and trains there, with rl_zoo3's
   hyperparameters: PPO on CartPole-v1 (1e5 steps), SAC on MountainCarContinuous-v0 (5e4
   steps), and PPO on MountainCarContinuous-v0 with ``normalize: true`` saved in rl_zoo3's run
   layout (``<run>/<env>.zip``, ``<run>/<env>/{args.yml, config.yml, vecnormalize.pkl}``).
2. Here (SB3 2.9 / gymnasium 1.x): what SB3 itself gives (``evaluate_policy`` after a load with
   ``custom_objects``, the route SB3 offers), what ``rq eval`` gives (safe load: nothing
   unpickled), then ``rq customize`` of the two plain zips with the add-ons of customize.md and
   the result next to customize.md's numbers for rq's own priors.

Stages are resumable (a finished stage is not redone). Writes benchmarks/results/old-stack.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from common import RESULTS, ROOT, RUNS, fmt, load_json, pct, stage

from rqcli.io_utils import atomic_write_json, atomic_write_text

OUT = RUNS / "old-stack"
REWARDS = ROOT.parent / "rewards"
OLD_PINS = ["stable-baselines3==2.0.0", "gymnasium==0.28.1", "numpy<2", "torch==2.13.0+cpu"]

TRAIN = r"""
import json, sys
from collections import OrderedDict
from pathlib import Path
import gymnasium as gym, numpy as np, stable_baselines3 as sb3, torch, yaml
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize
torch.set_num_threads(1)
out = Path(sys.argv[1]); out.mkdir(parents=True, exist_ok=True)
lin = lambda v: (lambda p: p * v)
if not (out / "ppo-cartpole.zip").exists():
    env = make_vec_env("CartPole-v1", n_envs=8, seed=0)
    m = PPO("MlpPolicy", env, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20,
            ent_coef=0.0, learning_rate=lin(1e-3), clip_range=lin(0.2), seed=0, device="cpu")
    m.learn(100_000); m.save(out / "ppo-cartpole.zip")
if not (out / "sac-mountaincar.zip").exists():
    m = SAC("MlpPolicy", "MountainCarContinuous-v0", learning_rate=3e-4, buffer_size=50000,
            batch_size=512, ent_coef=0.1, train_freq=32, gradient_steps=32, gamma=0.9999, tau=0.01,
            learning_starts=0, use_sde=True, policy_kwargs=dict(log_std_init=-3.67, net_arch=[64, 64]),
            seed=0, device="cpu")
    m.learn(50_000); m.save(out / "sac-mountaincar.zip")
run = out / "zoo-ppo-mountaincar" / "MountainCarContinuous-v0_1"
if not (run / "MountainCarContinuous-v0.zip").exists():
    (run / "MountainCarContinuous-v0").mkdir(parents=True, exist_ok=True)
    env = VecNormalize(make_vec_env("MountainCarContinuous-v0", n_envs=1, seed=0), norm_reward=True)
    m = PPO("MlpPolicy", env, batch_size=256, n_steps=8, gamma=0.9999, learning_rate=7.77e-05,
            ent_coef=0.00429, clip_range=0.1, n_epochs=10, gae_lambda=0.9, max_grad_norm=5,
            vf_coef=0.19, use_sde=True, policy_kwargs=dict(log_std_init=-3.29, ortho_init=False),
            seed=0, device="cpu")
    m.learn(20_000)
    m.save(run / "MountainCarContinuous-v0.zip")
    env.save(str(run / "MountainCarContinuous-v0" / "vecnormalize.pkl"))
    args = OrderedDict(sorted({"algo": "ppo", "env": "MountainCarContinuous-v0", "seed": 0}.items()))
    (run / "MountainCarContinuous-v0" / "args.yml").write_text(yaml.dump(args))
    cfg = OrderedDict([("n_envs", 1), ("n_timesteps", 20000.0), ("normalize", True), ("policy", "MlpPolicy")])
    (run / "MountainCarContinuous-v0" / "config.yml").write_text(yaml.dump(cfg))
(out / "versions.json").write_text(json.dumps({"stable_baselines3": sb3.__version__,
    "gymnasium": gym.__version__, "numpy": np.__version__, "torch": torch.__version__}))
"""


def build_old_stack(venv: Path) -> None:
    py = venv / "bin" / "python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "-q", *OLD_PINS, "pyyaml"], check=True)


def sb3_reference(zip_path: Path, env_id: str, cls_name: str, episodes: int, stats=None) -> dict:
    """What SB3 2.9 itself gives: load with custom_objects (its documented route), evaluate_policy."""
    import gymnasium as gym
    import stable_baselines3 as sb3
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    env = DummyVecEnv([lambda: gym.make(env_id)])
    if stats is not None:
        env = VecNormalize.load(str(stats), env)  # SB3's own loader: unpickles the file
        env.training, env.norm_reward = False, False
    model = getattr(sb3, cls_name).load(
        zip_path,
        custom_objects={
            "observation_space": env.observation_space,
            "action_space": env.action_space,
            "lr_schedule": lambda _: 0.0,
            "clip_range": lambda _: 0.0,
        },
        device="cpu",
    )
    env.seed(1_000_000)
    rewards, lengths = evaluate_policy(
        model, env, n_eval_episodes=episodes, deterministic=True, return_episode_rewards=True
    )
    return {"mean_reward": float(sum(rewards) / len(rewards)), "episodes": len(rewards)}


def rq_eval(model, task: str, addon, episodes: int) -> dict:
    from rqcli.evaluation import evaluate

    return evaluate(model, task, addon=addon, episodes=episodes, seed=1_000_000)["summary"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--venv", default="/tmp/rq-old-stack")
    ap.add_argument("--episodes", type=int, default=200)
    args = ap.parse_args()
    venv = Path(args.venv)
    res_path = OUT / "results.json"
    results = load_json(res_path, {})
    t0 = time.time()
    stage("old stack venv", venv / "bin" / "python", lambda: build_old_stack(venv))
    stage(
        "train with SB3 2.0",
        OUT / "versions.json",
        lambda: subprocess.run(
            ["taskset", "-c", "0", str(venv / "bin" / "python"), "-c", TRAIN, str(OUT)], check=True
        ),
    )
    versions = json.loads((OUT / "versions.json").read_text())
    zoo = OUT / "zoo-ppo-mountaincar" / "MountainCarContinuous-v0_1"
    cases = {
        "ppo-cartpole": (OUT / "ppo-cartpole.zip", "CartPole-v1", "PPO", "cartpole", None),
        "sac-mountaincar": (
            OUT / "sac-mountaincar.zip",
            "MountainCarContinuous-v0",
            "SAC",
            "mountaincar",
            None,
        ),
        "zoo-ppo-mountaincar": (
            zoo,
            "MountainCarContinuous-v0",
            "PPO",
            "mountaincar",
            zoo / "MountainCarContinuous-v0" / "vecnormalize.pkl",
        ),
    }
    for name, (path, env_id, cls_name, task, stats) in cases.items():
        entry = results.setdefault(name, {})
        if "sb3" not in entry:
            zip_path = path if path.suffix == ".zip" else path / f"{env_id}.zip"
            entry["sb3"] = sb3_reference(zip_path, env_id, cls_name, args.episodes, stats)
        if "rq" not in entry:
            entry["rq"] = rq_eval(path, task, None, args.episodes)
        atomic_write_json(res_path, results)
    custom = {
        "ppo-cartpole": ("cartpole", REWARDS / "cartpole_center.yaml", "auto", 100_000),
        "sac-mountaincar": ("mountaincar", REWARDS / "mountaincar_no_negative.py", "prior", 50_000),
    }
    from rqcli.customization import customize

    for name, (task, addon, omega, steps) in custom.items():
        entry = results[name]
        run = OUT / f"customize-{name}"
        if "custom" not in entry:
            if not (run / "model.zip").exists():
                start = time.time()
                customize(
                    cases[name][0],
                    addon,
                    task=task,
                    omega_prime=omega,
                    timesteps=steps,
                    seed=0,
                    out=run,
                    eval_episodes=0,
                    progress=False,
                )
                entry["train_s"] = time.time() - start
            entry["prior_addon"] = rq_eval(cases[name][0], task, addon, args.episodes)
            entry["custom"] = rq_eval(run / "model.zip", task, addon, args.episodes)
            entry["omega_prime"] = json.loads((run / "metrics.json").read_text())["prior_scale"]
            atomic_write_json(res_path, results)
    atomic_write_text(RESULTS / "old-stack.md", report(results, versions, time.time() - t0))


def report(results: dict, versions: dict, wall: float) -> str:
    lines = [
        "# Priors from an older stack, opened and customized by rq",
        "",
        "Command: `.venv/bin/python benchmarks/old_stack.py` (this 2-core CPU machine).",
        f"Saved by stable-baselines3 {versions['stable_baselines3']}, gymnasium "
        f"{versions['gymnasium']}, numpy {versions['numpy']}, torch {versions['torch']}, with "
        "rl_zoo3's hyperparameters; opened here by SB3 2.9 / gymnasium 1.x. 200 deterministic "
        "episodes, episode i seeded 1000000 + i.",
        "",
        "## Loading: SB3 itself vs rq",
        "",
        "SB3: `Class.load(zip, custom_objects={spaces, schedules})` (VecNormalize.load for the "
        "statistics), `evaluate_policy`: the env's own reward. rq: `rq eval` (nothing unpickled).",
        "",
        "| zip | SB3 2.9: mean env reward | rq: success | rq: basic return | rq: obs normalization |",
        "|---|---|---|---|---|",
    ]
    for name, e in results.items():
        rq = e["rq"]
        lines.append(
            f"| {name} | {e['sb3']['mean_reward']:.2f} | {pct(rq.get('success_rate'))} | "
            f"{fmt(rq.get('basic_return'))} | {'on' if rq.get('obs_normalization') else 'off'} |"
        )
    lines += [
        "",
        "## Customization from the old zips",
        "",
        "| prior | add-on | omega' | train steps | prior: success, basic, metric | residual: success, basic, metric | rq's own prior (customize.md) |",
        "|---|---|---|---|---|---|---|",
    ]
    refs = {
        "ppo-cartpole": ("abs_x", "soft-DQN prior: abs_x ratio 0.41, success 100 %"),
        "sac-mountaincar": ("n_neg", "SAC prior: n_neg ratio 0.80, success 100 %"),
    }
    for name, (metric, ref) in refs.items():
        e = results.get(name, {})
        if "custom" not in e:
            continue
        p, c = e["prior_addon"], e["custom"]
        ratio = c[metric]["mean"] / p[metric]["mean"] if p[metric]["mean"] else float("nan")
        lines.append(
            f"| {name} | {metric} | {e['omega_prime']['omega_prime']:.4g} | "
            f"{'1e5' if 'cartpole' in name else '5e4'} | {pct(p['success_rate'])}, {fmt(p['basic_return'])}, "
            f"{fmt(p[metric], 3)} | {pct(c['success_rate'])}, {fmt(c['basic_return'])}, {fmt(c[metric], 3)} "
            f"(**{ratio:.2f}x**) | {ref} |"
        )
    lines += ["", f"Total wall time of this invocation: {wall:.0f} s (finished stages are reused)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
