"""``rq train-prior --init-from ZIP``: start a new run from a saved model's weights.

A shipped prior is policy-only (no replay buffer, no optimizer state), so ``--resume`` cannot
continue it on another machine. ``--init-from`` builds the run's model as usual (the run's own
hyperparameters, a fresh replay buffer and optimizers) and then copies in the saved model's
network weights, and for SAC its learned entropy coefficient, read through the same safe
loader as every zip (nothing is unpickled). Training then proceeds as a new run of
``--timesteps`` steps: an off-policy algorithm first collects ``learning_starts`` steps with
random actions (SB3's warm-up) to refill its buffer, then trains the copied networks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rqcli.errors import RQError


def init_from(model, source: str | Path, task, algo: str) -> dict[str, Any]:
    """Copy ``source``'s policy weights (and SAC's ``log_ent_coef``) into ``model``.

    Refused: a zip of another algorithm, or one whose networks differ in shape from the run's
    (another ``net_arch``): the message names the first mismatched tensor. Returns the record
    written to the run's ``config.yaml`` (path, sha256, steps the source had trained)."""
    from rqcli.serialization import file_hash, load_model, read_zip_data
    from rqcli.sources import resolve_source
    from rqcli.zipdata import detect_algo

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
    return record
