"""rq: policy customization by residual Q-learning (Li et al., NeurIPS 2023).

Library entry points (the CLI is a thin layer over these):
``get_task``, ``load_addon``, ``make_env`` / ``make_vec_env`` (reward channels).
"""

from rqcli.errors import RQError

__version__ = "0.1.0"
__all__ = ["RQError", "__version__"]
