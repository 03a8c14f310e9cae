"""Every algorithm rq trains or loads, by the name recorded in its zip (rl_zoo3's ``ALGOS``).

``ALGOS`` maps a name to its class: SB3's own algorithms (priors trained elsewhere), rq's soft
DQN (priors), sb3-contrib's QR-DQN and TQC (priors), residual Q-learning (``residual-dqn``, ``residual-sac``) and the appendix-F
baselines. ``METHOD_ALGOS`` maps a customization method to its (discrete, continuous) algorithm.
"""

from __future__ import annotations

import gymnasium as gym
from sb3_contrib import QRDQN, TQC
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3

from rqcli.algos.greedy import GreedyDQN, GreedySAC
from rqcli.algos.hooked_sac import HookedSAC
from rqcli.algos.kl_reward import KLRewardDQN, KLRewardSAC
from rqcli.algos.likelihood_reward import LikelihoodRewardDQN, LikelihoodRewardSAC
from rqcli.algos.prior_carrier import PriorCarrier
from rqcli.algos.residual_dqn import ResidualSoftDQN
from rqcli.algos.residual_sac import ResidualSAC
from rqcli.algos.soft_dqn import SoftDQN
from rqcli.errors import RQError
from rqcli.tasks import Task

ALGOS: dict[str, type] = {
    "dqn": DQN,
    "ppo": PPO,
    "a2c": A2C,
    "sac": SAC,
    "td3": TD3,
    "ddpg": DDPG,
    "qrdqn": QRDQN,  # sb3-contrib: priors only
    "tqc": TQC,
    "soft-dqn": SoftDQN,
    "residual-dqn": ResidualSoftDQN,
    "residual-sac": ResidualSAC,
    "greedy-dqn": GreedyDQN,
    "greedy-sac": GreedySAC,
    "likelihood-dqn": LikelihoodRewardDQN,
    "likelihood-sac": LikelihoodRewardSAC,
    "kl-dqn": KLRewardDQN,
    "kl-sac": KLRewardSAC,
}

METHOD_ALGOS: dict[str, tuple[str, str]] = {  # method -> (discrete algo, continuous algo)
    "residual": ("residual-dqn", "residual-sac"),
    "greedy": ("greedy-dqn", "greedy-sac"),
    "likelihood-reward": ("likelihood-dqn", "likelihood-sac"),
    "kl-reward": ("kl-dqn", "kl-sac"),
    "full": ("soft-dqn", "sac"),
}

# what ``rq train-prior`` trains (RL); the discrete-only and continuous-only among them
RL_ALGOS = ("soft-dqn", "dqn", "ppo", "a2c", "sac", "td3")
DISCRETE_ONLY = {"soft-dqn", "dqn"}
CONTINUOUS_ONLY = {"sac", "td3"}


def check_algo_fits(algo: str, task: Task) -> None:
    _, act_space = task.spaces()
    discrete = isinstance(act_space, gym.spaces.Discrete)
    if algo in DISCRETE_ONLY and not discrete:
        raise RQError(
            f"{algo} needs discrete actions, but task '{task.name}' has {act_space}; use sac, td3 or ppo"
        )
    if algo in CONTINUOUS_ONLY and discrete:
        raise RQError(
            f"{algo} needs continuous actions, but task '{task.name}' has {act_space}; use soft-dqn, dqn or ppo"
        )


def algo_class(algo: str):
    if algo not in ALGOS:
        raise RQError(
            f"unknown algorithm '{algo}'; choose one of {', '.join(RL_ALGOS)} (or --method gail/bc)"
        )
    return ALGOS[algo]


__all__ = [
    "RL_ALGOS",
    "algo_class",
    "check_algo_fits",
    "ALGOS",
    "METHOD_ALGOS",
    "GreedyDQN",
    "GreedySAC",
    "HookedSAC",
    "KLRewardDQN",
    "KLRewardSAC",
    "LikelihoodRewardDQN",
    "LikelihoodRewardSAC",
    "PriorCarrier",
    "ResidualSAC",
    "ResidualSoftDQN",
    "SoftDQN",
]
