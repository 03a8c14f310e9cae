"""Wall time per env step: residual soft DQN vs SB3 DQN, residual SAC vs SB3 SAC.

Identical hyperparameters (the task's YAML entries), same seeds, interleaved repeats in one
run; the ratio of medians is the cost of customization (target <= 1.15).

    .venv/bin/python benchmarks/perf_residual.py [--dqn-steps 20000] [--sac-steps 6000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from common import RESULTS, ROOT, RUNS
from stable_baselines3 import DQN, SAC

from rqcli.addons import load_addon
from rqcli.algos.residual_dqn import ResidualSoftDQN
from rqcli.algos.residual_sac import ResidualSAC
from rqcli.algos.soft_dqn import SoftDQN
from rqcli.channels import make_vec_env
from rqcli.config import algo_kwargs, resolve_hyperparams
from rqcli.io_utils import atomic_write_text
from rqcli.serialization import load_prior
from rqcli.tasks import get_task

REWARDS = ROOT.parent / "rewards"


def _prior(task, algo_cls, hp, path, action_dim=None):
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        kwargs = algo_kwargs(hp, action_dim)
        kwargs.pop("alpha", None)
        algo_cls("MlpPolicy", make_vec_env(task, seed=0), seed=0, device="cpu", **kwargs).save(path)
    return load_prior(path, task)


def time_learn(make, steps: int) -> float:
    model = make()
    t0 = time.perf_counter()
    model.learn(steps)
    return (time.perf_counter() - t0) / steps


def run(dqn_steps: int, sac_steps: int, repeats: int) -> list[dict]:
    """Time residual vs vanilla on CartPole (soft DQN / DQN) and MountainCar (SAC); one row each."""
    torch.set_num_threads(1)
    rows = []
    cp = get_task("cartpole")
    cp_addon = load_addon(str(REWARDS / "cartpole_center.yaml"), cp)
    hp = resolve_hyperparams("soft-dqn", "cartpole")
    kw = {k: v for k, v in algo_kwargs(hp).items() if k != "alpha"}
    kw["learning_starts"] = 1000
    prior = _prior(cp, SoftDQN, hp, RUNS / "perf" / "cartpole_prior.zip")

    def cp_env():
        return make_vec_env(cp, cp_addon, channel="addon", seed=0)

    rows.append(
        _compare(
            "CartPole: residual soft DQN / SB3 DQN",
            lambda: DQN("MlpPolicy", cp_env(), seed=0, device="cpu", **kw),
            lambda: ResidualSoftDQN(
                "MlpPolicy",
                cp_env(),
                prior=prior,
                omega_prime=1.0,
                alpha_hat=1.0,
                seed=0,
                device="cpu",
                **kw,
            ),
            dqn_steps,
            repeats,
        )
    )

    mc = get_task("mountaincar")
    mc_addon = load_addon(str(REWARDS / "mountaincar_no_negative.py"), mc)
    hp = resolve_hyperparams("sac", "mountaincar")
    kw = algo_kwargs(hp, 1)
    sprior = _prior(mc, SAC, hp, RUNS / "perf" / "mountaincar_prior.zip", 1)
    kw_res = {k: v for k, v in kw.items() if k != "ent_coef"}

    def mc_env():
        return make_vec_env(mc, mc_addon, channel="addon", seed=0)

    rows.append(
        _compare(
            "MountainCar: residual SAC / SB3 SAC",
            lambda: SAC("MlpPolicy", mc_env(), seed=0, device="cpu", **kw),
            lambda: ResidualSAC(
                "MlpPolicy",
                mc_env(),
                prior=sprior,
                omega_prime=0.1,
                alpha_hat=0.1,
                seed=0,
                device="cpu",
                **kw_res,
            ),
            sac_steps,
            repeats,
        )
    )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dqn-steps", type=int, default=20000)
    ap.add_argument("--sac-steps", type=int, default=6000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = run(args.dqn_steps, args.sac_steps, args.repeats)
    lines = [
        "# Residual vs vanilla step time",
        "",
        "Same hyperparameters (task YAMLs), same seeds, interleaved repeats in one run, 1 torch thread, "
        "this 2-core CPU machine. Time per env step includes env stepping, acting and training.",
        "",
        "| comparison | steps | vanilla ms/step (median) | residual ms/step (median) | ratio | target |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['steps']} | {r['base'] * 1e3:.3f} | {r['res'] * 1e3:.3f} | "
            f"**{r['ratio']:.3f}** | <= 1.15 |"
        )
    lines += ["", "Reproduce: `.venv/bin/python benchmarks/perf_residual.py`"]
    atomic_write_text(RESULTS / "perf_residual.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def _compare(name, base, res, steps, repeats):
    tb, tr = [], []
    for _ in range(repeats):
        tb.append(time_learn(base, steps))
        tr.append(time_learn(res, steps))
        print(
            f"{name}: vanilla {tb[-1] * 1e3:.3f} ms/step, residual {tr[-1] * 1e3:.3f} ms/step",
            flush=True,
        )
    b, r = statistics.median(tb), statistics.median(tr)
    return {"name": name, "steps": steps, "base": b, "res": r, "ratio": r / b}


if __name__ == "__main__":
    main()
