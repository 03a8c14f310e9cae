"""Train a prior, customize it, evaluate both: the library API from a script.

python examples/library_pipeline.py            # the README's budgets (a few minutes)
RQ_EXAMPLE_STEPS=300 python examples/library_pipeline.py   # a smoke run
"""

import os
import sys
from pathlib import Path

from rqcli import customize, evaluate, train_prior

STEPS = int(os.environ.get("RQ_EXAMPLE_STEPS", "100000"))
OUT = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/example-pipeline")
TINY = {"learning_starts": 50, "eval_freq": max(STEPS // 2, 1)} if STEPS < 5000 else {}

prior = train_prior(
    "cartpole", "soft-dqn", timesteps=STEPS, seed=0, out=OUT / "prior", hp=TINY or None
)
custom = customize(
    prior.run_dir,  # a run directory: its best evaluated model
    "cartpole_center",  # a shipped add-on, by name
    timesteps=max(STEPS // 2, 100),
    seed=0,
    out=OUT / "custom",
    hp={k: v for k, v in TINY.items() if k != "eval_freq"} or None,
)
print(custom.metrics["kept_task"]["line"])
for name, model in (("prior", prior.run_dir), ("customized", custom.model_path)):
    summary = evaluate(model, "cartpole", addon="cartpole_center", episodes=20)["summary"]
    print(f"{name}: success {summary['success_rate']:.0%}, mean |x| {summary['abs_x']['mean']:.3f}")
