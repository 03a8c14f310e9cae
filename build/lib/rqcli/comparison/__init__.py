"""``rq compare``: methods x seeds on one task, the same budget and the same evaluation episodes.

``compare(task, prior, addon, methods, timesteps, seeds, episodes, out)``:

- **trained methods** (``residual`` and the baselines of appendix F: ``greedy``,
  ``kl-reward``, ``likelihood-reward``, ``full``; see :data:`rqcli.algos.METHOD_ALGOS`):
  one :func:`rqcli.customization.customize` run per (method, seed) into
  ``<out>/runs/<method>_<seed>``, every one with the same ``timesteps``, ``hp``, omega',
  alpha_hat and prior temperature;
- ``prior``: the prior zip as it is (no training seed: one row);
- ``mcts``: residual max-ent MCTS (zero-shot, :func:`rqcli.planning.plan_episodes`;
  discrete actions only) on ``min(episodes, mcts_episodes)`` episodes (one row).

Every policy is scored on the same episodes: :func:`rqcli.evaluation.evaluate` with
``seed=EVAL_SEED`` (episode ``i`` reset with ``EVAL_SEED + i``, deterministic actions); the
planner plays the first of those episodes.

**Resumable.** A finished (method, seed) writes ``<out>/runs/<unit>/eval.json`` (summary,
per-episode records, the settings it was made with). A rerun skips the units whose
``eval.json`` matches the current settings; a run dir with ``model.zip`` but no ``eval.json``
is only evaluated; one without ``model.zip`` (interrupted training) is deleted and retrained.
Changing the evaluation settings (``episodes``) re-evaluates the trained models; changing
the training settings (timesteps, hp, prior, add-on, ...) of an existing run dir is an
:class:`RQError` (pick another ``out``): trained models are never deleted silently.

**Outputs** in ``out``: ``results.json``, ``results.md`` (a table shaped like appendix
Table 6), ``bars.png``, ``curves.png`` and ``scatter.png`` (:mod:`rqcli.comparison.plots`).

The modules, in import order (each imports only those before it):

- :mod:`~rqcli.comparison.methods`: the method names, labels and shared constants;
- :mod:`~rqcli.comparison.units`: the units of work and their resume fingerprints;
- :mod:`~rqcli.comparison.stats`: aggregates over seeds, IQM intervals;
- :mod:`~rqcli.comparison.report`: the results.json dict, results.md, writing files;
- :mod:`~rqcli.comparison.plots`: the PNGs;
- :mod:`~rqcli.comparison.progress`: the progress bar / callback;
- :mod:`~rqcli.comparison.inputs`: input checks, loading, the planner's settings;
- :mod:`~rqcli.comparison.execute`: one unit as plain data (``UnitSpec``) and ``run_unit``;
- :mod:`~rqcli.comparison.runner`: :func:`compare`, the units as jobs on a backend.

**Backends** (:mod:`rqcli.backends`, ``docs/scaling.md``): the units are independent and run
in this process (default), in a local process pool (``workers=K``) or as Ray tasks
(``backend="ray"``, ``address=...``), with the same results; ``<out>/status.json`` holds every
unit's state (queued / running on node N / retrying / done / failed).
"""

from rqcli.comparison.methods import (
    DEFAULT_METHODS,
    EVAL_SEED,
    MCTS_DEFAULTS,
    METHOD_LABELS,
    METHODS,
    TRAINED_METHODS,
)
from rqcli.comparison.progress import make_progress
from rqcli.comparison.report import LOWER_IS_BETTER, results_markdown
from rqcli.comparison.runner import compare
from rqcli.comparison.stats import aggregate, iqm_intervals

__all__ = [
    "DEFAULT_METHODS",
    "EVAL_SEED",
    "LOWER_IS_BETTER",
    "MCTS_DEFAULTS",
    "METHODS",
    "METHOD_LABELS",
    "TRAINED_METHODS",
    "aggregate",
    "compare",
    "iqm_intervals",
    "make_progress",
    "results_markdown",
]
