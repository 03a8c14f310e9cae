"""The basic-vs-add-on front over omega' for a prior: how to pick omega'.

python examples/sweep_front.py PRIOR_RUN_OR_ZIP [OUT]     RQ_EXAMPLE_STEPS=200 for a smoke run
"""

import os
import sys

from rqcli.sweep import sweep

STEPS = int(os.environ.get("RQ_EXAMPLE_STEPS", "50000"))
front = sweep(
    sys.argv[1],
    "cartpole_center",
    omega_primes="0.3x,1x,3x",
    seeds=(0, 1),
    timesteps=STEPS,
    episodes=20 if STEPS < 5000 else 200,
    out=sys.argv[2] if len(sys.argv) > 2 else "runs/example-sweep",
    full=False,
    hp={"learning_starts": 50} if STEPS < 5000 else None,
)
print(
    "knee at omega' =",
    front["knee"],
    "; best with the task kept:",
    front["best_kept"],
    "; files:",
    ", ".join(front["files"].values()),
)
