"""rq: policy customization by residual Q-learning (Li et al., NeurIPS 2023).

The library behind the ``rq`` command line; every command is one of these functions::

    from rqcli import train_prior, customize, evaluate, compare, plan_episodes

    prior = train_prior("cartpole", "soft-dqn", timesteps=100_000, seed=0)
    custom = customize(prior.model_path, "rewards/cartpole_center.yaml", seed=0)
    print(evaluate(custom.model_path, "cartpole", episodes=200)["summary"])

Loading: ``load_model`` (any SB3 zip, never unpickled), ``load_prior`` (its log pi),
``load_addon`` (a YAML or Python add-on reward), ``get_task``. The names are imported on
first use, so ``import rqcli`` stays cheap.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from rqcli.errors import RQError

__version__ = "0.1.0"

_ENTRY_POINTS = {
    "train_prior": "rqcli.training",
    "customize": "rqcli.customization",
    "CustomizeSettings": "rqcli.customization",
    "evaluate": "rqcli.evaluation",
    "compare": "rqcli.comparison",
    "plan_episodes": "rqcli.planning",
    "PlanSettings": "rqcli.planning.settings",
    "load_model": "rqcli.serialization",
    "load_prior": "rqcli.serialization",
    "load_addon": "rqcli.addons",
    "get_task": "rqcli.tasks",
    "resolve_omega_prime": "rqcli.omega",
}

__all__ = ["RQError", "__version__", *_ENTRY_POINTS]


def __getattr__(name: str) -> Any:
    if name in _ENTRY_POINTS:
        return getattr(import_module(_ENTRY_POINTS[name]), name)
    raise AttributeError(f"module 'rqcli' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
