"""Where a model comes from: a zip, an rq run directory, or an rl_zoo3 run directory.

``resolve_source(path)`` turns what a user names into one :class:`ModelSource`: the zip to
load, its VecNormalize statistics file, the env id / task and hyperparameters its run recorded,
and whether that run normalized observations. Layouts:

- **rq**: ``RUN/config.yaml``, ``RUN/model.zip`` (final), ``RUN/best_model.zip`` (best periodic
  evaluation on the basic reward), ``RUN/checkpoints/model.zip``, statistics beside the zip.
- **rl_zoo3**: ``RUN/<env_id>.zip`` (final), ``RUN/best_model.zip``, ``RUN/rl_model_<N>_steps.zip``
  (checkpoints), ``RUN/<env_id>/{args.yml, config.yml, vecnormalize.pkl}``; a checkpoint's
  statistics are ``RUN/rl_model_vecnormalize_<N>_steps.pkl`` when rl_zoo3 saved them.
- a bare zip: statistics beside it (SB3's habit), nothing else known.

A run directory gives its **best** model when it has one (the policy its periodic evaluation
rated highest), else its final one; ``pick="final"`` / ``checkpoint=N`` choose otherwise
(rl_zoo3's ``enjoy --load-best`` / ``--load-checkpoint N``). rl_zoo3 writes ``args.yml`` and
``config.yml`` as Python-tagged ``OrderedDict`` YAML; they are read with a safe loader that
understands only that tag. A run whose hyperparameters say ``normalize`` but whose statistics
file is missing is refused: evaluating it on raw observations gives a different policy
(an rl_zoo3 PPO Mountain Car agent scored 0 % instead of 100 % that way). A run trained on
another version of a task's env (gym's ``Hopper-v3``, rq's ``Hopper-v5``) is stated in one
warning line (:class:`EnvVersionWarning`), once a process.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rqcli.errors import RQError
from rqcli.safe_read import BoundedLoader, check_regular_file, load_json_file, load_yaml_file

STATS = "vecnormalize.pkl"
PICKS = ("auto", "best", "final")


@dataclass(frozen=True)
class ModelSource:
    """A resolved model: the zip, its statistics, and what its run recorded."""

    zip: Path
    layout: str  # "rq", "rl_zoo3" or "zip"
    run_dir: Path | None = None
    env_id: str | None = None
    task: str | None = None
    algo: str | None = None
    hyperparams: dict[str, Any] = field(default_factory=dict)
    stats: Path | None = None
    normalize: bool | None = None  # what the run's hyperparameters say (None: not recorded)

    def describe(self) -> str:
        norm = "on" if self.stats else "off"
        return f"{self.zip} ({self.layout} layout, observation normalization {norm})"


class EnvVersionWarning(UserWarning):
    """An rl_zoo3 run's env is rq's task at another version (gym's Hopper-v3, rq's Hopper-v5)."""


_NOTED: set[str] = set()


def env_version_note(env_id: str) -> str | None:
    """One line when ``env_id`` is not a task's env id but names its env at another version."""
    from rqcli.tasks import TASKS

    def base(name: str) -> str:
        return re.sub(r"-v\d+$", "", name.split(":")[-1]).lower()

    if any(t.env_id == env_id for t in TASKS.values()):
        return None
    same = [t for t in TASKS.values() if base(t.env_id) == base(env_id)]
    if len(same) != 1:
        return None
    return (
        f"this agent was trained on {env_id}; rq's task {same[0].name} is {same[0].env_id}: "
        "the env version differs (docs/tasks.md compares them)"
    )


class _ZooLoader(BoundedLoader):
    """yaml.SafeLoader plus rl_zoo3's ``!!python/object/apply:collections.OrderedDict``."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    pairs = loader.construct_sequence(node, deep=True)
    if pairs and isinstance(pairs[0], list) and len(pairs) == 1 and isinstance(pairs[0][0], list):
        pairs = pairs[0]  # yaml.dump writes OrderedDict([...]) as a one-item argument list
    if not all(isinstance(p, list | tuple) and len(p) == 2 for p in pairs):
        raise yaml.constructor.ConstructorError(
            None, None, "an OrderedDict of pairs", node.start_mark
        )
    return {k: v for k, v in pairs if isinstance(k, str | int | float | bool)}


_ZooLoader.add_constructor(
    "tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict
)


def read_zoo_yaml(path: Path) -> dict[str, Any]:
    """rl_zoo3's args.yml / config.yml (an OrderedDict or a plain mapping) -> dict."""
    try:
        data = load_yaml_file(path, "rl_zoo3 record", _ZooLoader)
    except RQError as exc:
        raise RQError(f"cannot read {path}: {exc}") from None
    if isinstance(data, list):  # config.yml: a list of [key, value] pairs
        pairs = [p for p in data if isinstance(p, list | tuple) and len(p) == 2]
        data = {k: v for k, v in pairs if isinstance(k, str)}
    return data if isinstance(data, dict) else {}


def _normalize_flag(value: Any) -> bool | None:
    """rl_zoo3's ``normalize``: true/false or a ``"dict(norm_obs=..., ...)"`` string."""
    if value is None:
        return None
    if isinstance(value, bool):
        return value
    text = str(value).replace(" ", "")
    if "norm_obs=False" in text:
        return False
    return text.lower() not in ("false", "0", "none", "")


def _zoo_meta(zoo_dir: Path) -> dict[str, Any]:
    args = read_zoo_yaml(zoo_dir / "args.yml") if (zoo_dir / "args.yml").is_file() else {}
    config = read_zoo_yaml(zoo_dir / "config.yml") if (zoo_dir / "config.yml").is_file() else {}
    return {"args": args, "config": config}


def _zoo_dir(run: Path) -> Path | None:
    """The ``<env_id>/`` folder of an rl_zoo3 run (the one holding args.yml or config.yml)."""
    if not run.is_dir():
        return None
    for child in sorted(run.iterdir()):
        if child.is_dir() and ((child / "args.yml").is_file() or (child / "config.yml").is_file()):
            return child
    return None


def _rq_config(run: Path) -> dict[str, Any] | None:
    cfg = run / "config.yaml"
    if not cfg.exists():
        return None
    data = load_yaml_file(cfg, "run config")
    return data if isinstance(data, dict) else None


def _pick(run: Path, final: Path, best: Path, pick: str) -> Path:
    if pick == "best":
        if not best.is_file():
            raise RQError(f"{run} has no {best.name} (the run evaluated no best model)")
        return best
    if pick == "final" or not best.is_file():
        if not final.is_file():
            raise RQError(f"{run} has no {final.name}; give the model's .zip")
        return final
    return best


def _checkpoint(run: Path, layout: str, n: int) -> tuple[Path, Path | None]:
    if layout == "rl_zoo3":
        path = run / f"rl_model_{n}_steps.zip"
        stats = run / f"rl_model_vecnormalize_{n}_steps.pkl"
        if not path.is_file():
            found = sorted(
                int(m.group(1))
                for p in run.glob("rl_model_*_steps.zip")
                if (m := re.match(r"rl_model_(\d+)_steps", p.stem))
            )
            raise RQError(f"{run} has no checkpoint at {n} steps; it has {found or 'none'}")
        return path, (stats if stats.is_file() else None)
    path = run / "checkpoints" / "model.zip"
    state = run / "checkpoints" / "state.json"
    import json

    steps = json.loads(state.read_text()).get("num_timesteps") if state.is_file() else None
    if not path.is_file() or steps != n:
        have = f"its checkpoint is at {steps} steps" if steps is not None else "it has none"
        raise RQError(f"{run} has no checkpoint at {n} steps ({have})")
    return path, None


def resolve_source(
    path: str | Path, pick: str = "auto", checkpoint: int | None = None
) -> ModelSource:
    """What ``path`` (a zip or a run directory) names; see the module docstring for the rules."""
    if pick not in PICKS:
        raise RQError(f"unknown model pick {pick!r}; choose {', '.join(PICKS)}")
    p = Path(path)
    if not p.exists():
        p = shipped_prior(path)
    if not p.is_dir():
        check_regular_file(p, "model")  # a FIFO or a device: refused, never opened
    run = p if p.is_dir() else p.parent
    rq_cfg = _rq_config(run)
    zoo = None if rq_cfg is not None else _zoo_dir(run)
    if p.is_file() and zoo is None and rq_cfg is None:
        return ModelSource(
            zip=p, layout="zip", run_dir=None, stats=_beside(p), task=_card_task(p) or _zip_task(p)
        )
    if p.is_dir() and rq_cfg is None and zoo is None:
        raise RQError(
            f"{path} is neither an rq nor an rl_zoo3 run directory; give the model's .zip"
        )
    if rq_cfg is not None:
        layout, env_id = "rq", rq_cfg.get("env_id")
        hp = rq_cfg.get("hyperparams") or {}
        final, best = run / "model.zip", run / "best_model.zip"
        task, algo = rq_cfg.get("task"), rq_cfg.get("algo")
    else:
        meta = _zoo_meta(zoo)
        layout, env_id = "rl_zoo3", meta["args"].get("env") or zoo.name
        hp = meta["config"]
        final, best = run / f"{zoo.name}.zip", run / "best_model.zip"
        task, algo = None, meta["args"].get("algo")
    for name, value in (("env id", env_id), ("task", task), ("algo", algo)):
        if value is not None and not isinstance(value, str):
            raise RQError(
                f"{run}: the recorded {name} is {value!r}, not a name; its record is damaged"
            )
    if not isinstance(hp, dict):
        raise RQError(
            f"{run}: the recorded hyperparameters are not a mapping; its record is damaged"
        )
    hp = dict(hp)
    stats = None
    if checkpoint is not None:
        if p.is_file():
            raise RQError("--load-checkpoint needs a run directory, not a zip")
        zip_path, stats = _checkpoint(run, layout, int(checkpoint))
    elif p.is_file():
        zip_path = p
    else:
        zip_path = _pick(run, final, best, pick)
    if stats is None:
        stats = _beside(zip_path) or (
            zoo / STATS if zoo is not None and (zoo / STATS).is_file() else None
        )
    source = ModelSource(
        zip=zip_path,
        layout=layout,
        run_dir=run,
        env_id=str(env_id) if env_id else None,
        task=task,
        algo=algo,
        hyperparams=hp,
        stats=stats,
        normalize=_normalize_flag(hp.get("normalize")),
    )
    note = env_version_note(source.env_id) if layout == "rl_zoo3" and source.env_id else None
    if note and note not in _NOTED:  # once a process: a command resolves its model repeatedly
        _NOTED.add(note)
        warnings.warn(note, EnvVersionWarning, stacklevel=2)
    if source.normalize and source.stats is None:
        raise RQError(
            f"{zip_path} was trained with observation normalization (normalize: "
            f"{hp.get('normalize')!r} in its run's hyperparameters), but its statistics "
            f"({STATS}) are missing; put them beside the zip (or in {run}/<env_id>/)"
        )
    return source


def shipped_prior(name: str | Path) -> Path:
    """``cartpole/soft-dqn`` (or ``cartpole/soft-dqn.zip``) -> the shipped prior's zip, which
    an installed rq carries too; RQError naming the shipped ones when there is none."""
    from rqcli.tasks.base import PRIORS_DIR

    stem = str(name)[:-4] if str(name).endswith(".zip") else str(name)
    candidate = PRIORS_DIR / f"{stem}.zip"
    if re.fullmatch(r"[a-z0-9_-]+/[a-z0-9_-]+", stem) and candidate.is_file():
        return candidate
    shipped = sorted(
        str(z.relative_to(PRIORS_DIR).with_suffix("")) for z in PRIORS_DIR.glob("*/*.zip")
    )
    raise RQError(
        f"model not found: {name} (shipped priors, by name: {', '.join(shipped) or 'none'})"
    )


def _card_task(zip_path: Path) -> str | None:
    """The task named by the card beside a shipped prior (``soft-dqn.json`` for ``soft-dqn.zip``)."""
    card = zip_path.with_suffix(".json")
    if not card.is_file():
        return None
    try:
        data = load_json_file(card, "prior card")
    except RQError:
        return None  # a card is a convenience: an unreadable one is ignored, not trusted
    task = data.get("task") if isinstance(data, dict) else None
    return task if isinstance(task, str) else None


def _zip_task(zip_path: Path) -> str | None:
    """The task an rq-made zip records in its JSON (``rq_task``), or None."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(zip_path) as zf:
            info = zf.getinfo("data")
            if info.file_size > 64 * 1024 * 1024:
                return None
            task = json.loads(zf.read(info)).get("rq_task")
    except (zipfile.BadZipFile, KeyError, OSError, ValueError, RecursionError, AttributeError):
        return None  # not a readable zip: the loader says so in its own words
    return task if isinstance(task, str) else None


def _beside(zip_path: Path) -> Path | None:
    candidate = zip_path.parent / STATS
    return candidate if candidate.is_file() else None
