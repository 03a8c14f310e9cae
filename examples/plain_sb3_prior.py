"""Customize a policy trained by plain stable-baselines3 (not by rq), with a Python add-on.

python examples/plain_sb3_prior.py [OUT]      RQ_EXAMPLE_STEPS=300 for a smoke run
"""

import os
import sys
from pathlib import Path

import gymnasium as gym
from stable_baselines3 import PPO

from rqcli import customize, evaluate

STEPS = int(os.environ.get("RQ_EXAMPLE_STEPS", "100000"))
OUT = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/example-plain-sb3")
HERE = Path(__file__).parent

OUT.mkdir(parents=True, exist_ok=True)
ppo = PPO(
    "MlpPolicy", gym.make("CartPole-v1"), seed=0, device="cpu", n_steps=64 if STEPS < 5000 else 2048
)
ppo.learn(STEPS)
ppo.save(OUT / "ppo.zip")  # an ordinary SB3 zip

custom = customize(
    OUT / "ppo.zip",
    HERE / "stay_left.py",
    task="cartpole",
    omega_prime="auto",  # a PPO prior's log pi has large gaps: let rq scale omega'
    timesteps=max(STEPS // 2, 100),
    out=OUT / "custom",
    hp={"learning_starts": 50} if STEPS < 5000 else None,
)
summary = evaluate(custom.model_path, "cartpole", addon=HERE / "stay_left.yaml", episodes=10)[
    "summary"
]
print(f"customized: success {summary['success_rate']:.0%}, mean x {summary['mean_x']['mean']:.3f}")
