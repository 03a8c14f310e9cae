"""``rq train-prior --init-from ZIP``: start a new run from a saved model's weights.

A shipped prior is policy-only (no replay buffer, no optimizer state), so ``--resume`` cannot
continue it on another machine. ``--init-from`` builds the run's model as usual (the run's own
hyperparameters, a fresh replay buffer and optimizers) and then copies in the saved model's
network weights, and for SAC its learned entropy coefficient, read through the same safe
loader as every zip (nothing is unpickled). Training then proceeds as a new run of
``--timesteps`` steps.

Refilling the empty buffer: SB3's warm-up fills it with ``learning_starts`` uniform random
actions; for a good policy that data is far from what it does, the copied critic is refitted
on it by fresh optimizers and the actor follows: measured on Ant (a 5.2e5-step prior, basic
2500), the first evaluation after the warm-up fell to 4 (episodes of 230 steps). So SAC runs
as :class:`~rqcli.algos.hooked_sac.HookedSAC` (SB3's SAC updates, unchanged), whose actor
collects the ``learning_starts`` refill steps with its own stochastic actions, and whose actor
and entropy coefficient hold for ``learning_starts`` more steps while only the critics learn on
the refilled buffer. Other off-policy algorithms keep SB3's warm-up (and DQN's exploration
schedule: set ``exploration_initial_eps`` with ``--hp`` to start low).

It is a restart, not a resume: on Ant the training return still halves within ~10k steps of
the actor's first updates (with a 5x longer refill, and with alpha fixed), and the run is below
its source 1e5 steps later (benchmarks/results/init-from-ant.md). ``--resume`` of the run
directory continues with the run's own replay buffer and optimizers instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from stable_baselines3 import SAC

from rqcli.algos.hooked_sac import HookedSAC
from rqcli.errors import RQError
from rqcli.serialization import file_hash, load_model, read_zip_data
from rqcli.sources import resolve_source
from rqcli.zipdata import detect_algo


def warm_class(cls: type) -> type:
    """The class a warm-started run trains: SB3's SAC becomes HookedSAC (same updates), whose
    actor can collect the refill and wait for the critics."""
    return HookedSAC if cls is SAC else cls


def rewarm(model):
    """A resumed ``--init-from`` run's checkpoint, loaded as SB3's SAC, back as HookedSAC: its
    saved ``critic_warmup_steps`` / ``actor_collects_from_start`` hold again (same state, the
    subclass adds only these hooks)."""
    if type(model) is SAC:
        model.__class__ = HookedSAC
    return model


def init_from(model, source: str | Path, task, algo: str) -> dict[str, Any]:
    """Copy ``source``'s policy weights (and SAC's ``log_ent_coef``) into ``model``.

    Refused: a zip of another algorithm, or one whose networks differ in shape from the run's
    (another ``net_arch``): the message names the first mismatched tensor. Returns the record
    written to the run's ``config.yaml`` (path, sha256, steps the source had trained)."""
    path = resolve_source(source).zip if Path(source).is_dir() else Path(source)
    if not path.is_file():
        raise RQError(f"--init-from {source}: no such zip or run directory")
    data = read_zip_data(path)
    found = detect_algo(data)
    if found != algo:
        raise RQError(
            f"--init-from {path} is a {found} model; this run trains {algo}: pass --algo {found}"
        )
    saved = load_model(path, task=task, algo=algo)
    own = model.policy.state_dict()
    theirs = saved.policy.state_dict()
    for name, tensor in own.items():
        other = theirs.get(name)
        if other is None or other.shape != tensor.shape:
            got = "missing" if other is None else tuple(other.shape)
            raise RQError(
                f"--init-from {path}: its network differs from this run's ({name}: "
                f"{got} vs {tuple(tensor.shape)}); pass its policy_kwargs with --hp"
            )
    model.policy.load_state_dict(theirs)
    record: dict[str, Any] = {
        "path": str(path),
        "sha256": file_hash(path),
        "source_timesteps": int(data.get("num_timesteps", 0) or 0),
    }
    # SAC's entropy coefficient: alpha = exp(log_ent_coef), learned when ent_coef is "auto"
    mine, src = getattr(model, "log_ent_coef", None), getattr(saved, "log_ent_coef", None)
    if mine is not None and src is not None:
        mine.data.copy_(src.data.to(mine.device))
        record["ent_coef"] = float(src.detach().exp().item())
    if isinstance(model, HookedSAC):
        model.actor_collects_from_start = True
        # critics alone from learning_starts to 2 x learning_starts
        model.critic_warmup_steps = 2 * int(model.learning_starts)
        record["refill"] = f"the source's actor, {int(model.learning_starts)} steps"
        record["actor_holds_until"] = model.critic_warmup_steps
    elif hasattr(model, "replay_buffer"):
        record["refill"] = f"SB3's uniform random actions, {int(model.learning_starts)} steps"
    return record
