"""Loading saved policies: the one place where a zip (or a stats file) becomes a model.

A model zip and a ``vecnormalize.pkl`` are **data**: nothing in them is ever unpickled.

- The zip's ``data`` entry is JSON. SB3 stores objects it cannot write as JSON (spaces,
  schedules, classes) as base64 cloudpickles tagged ``:serialized:``. For every such entry we
  hand SB3's ``load(..., custom_objects=...)`` a replacement built from the entry's readable
  metadata (:func:`safe_replacements`), so SB3 never deserializes one: spaces from the task
  (or from the JSON bounds), schedules as constants (``_setup_model`` rebuilds them), classes
  by name from a whitelist, other entries dropped. Weights are read by SB3 with
  ``torch.load(weights_only=True)``. The same mechanism loads zips of older SB3/gym versions,
  whose pickles cannot be unpickled on today's stack.
- ``vecnormalize.pkl`` is read by a restricted unpickler that builds only numpy arrays and
  plain attribute bags (:func:`read_vecnormalize`).
- A customized zip carries its prior (``rq_prior.zip``); its recorded sha256 is checked before
  the prior is restored (:func:`attach_embedded_prior`).

``trust=True`` (``--trust-zip``) falls back to SB3's full load, which runs the zip's pickles.
"""

from __future__ import annotations

import hashlib
import inspect
import io
import warnings
import zipfile
from pathlib import Path

from rqcli.algos import ALGOS, PriorCarrier
from rqcli.algos.prior_carrier import read_embedded_prior
from rqcli.errors import RQError
from rqcli.normalization import ObsNormalizer
from rqcli.priors import PriorPolicy
from rqcli.sources import resolve_source
from rqcli.vecnormalize import read_vecnormalize
from rqcli.zipdata import (
    check_spaces,
    detect_algo,
    file_hash,
    policy_class,
    read_zip_data,
    safe_replacements,
)

__all__ = [
    "attach_embedded_prior",
    "check_spaces",
    "detect_algo",
    "file_hash",
    "load_model",
    "load_prior",
    "prior_from_bytes",
    "read_vecnormalize",
    "read_zip_data",
    "safe_replacements",
]


_SB3_OLD_DQN_NOTICE = "You are probably loading a DQN model saved with SB3 < 2.4.0"


# ---- models ----------------------------------------------------------------------------------
def load_model(
    path: str | Path,
    task=None,
    algo: str | None = None,
    device: str = "cpu",
    env=None,
    trust: bool = False,
    **load_kwargs,
):
    """Load any zip rq or SB3 produced, without unpickling anything (``trust`` opts out).

    ``task`` (a Task) checks the saved spaces and supplies them; without it they are rebuilt
    from the zip's JSON. A model that carries a prior gets it back (hash-checked).
    """
    if Path(path).is_dir():  # a run directory: its best model, else its final one
        path = resolve_source(path).zip
    data = read_zip_data(path)
    name = algo or detect_algo(data)
    if name not in ALGOS:
        raise RQError(f"unknown algorithm '{name}' in {path}; known: {', '.join(ALGOS)}")
    cls = ALGOS[name]
    obs_space = act_space = None
    if task is not None:
        obs_space, act_space = task.spaces()
        check_spaces(data, obs_space, act_space, path)
    if trust:  # SB3's own load, pickles included; a customized zip's guarded class by name
        custom = {"observation_space": obs_space, "action_space": act_space} if task else {}
        if issubclass(cls, PriorCarrier):
            custom["policy_class"] = policy_class(cls, data.get("policy_class"), path)
    else:
        custom = safe_replacements(data, cls, obs_space, act_space, path)
    try:
        with warnings.catch_warnings():  # SB3 fixing a DQN 1.x optimizer state: no use to rq
            warnings.filterwarnings("ignore", message=_SB3_OLD_DQN_NOTICE)
            model = cls.load(path, env=env, device=device, custom_objects=custom, **load_kwargs)
    except RQError:
        raise
    except Exception as exc:  # noqa: BLE001
        if task is None:
            raise RQError(f"cannot load {path} as {name}: {type(exc).__name__}: {exc}") from None
        try:  # e.g. an optimizer state saved by another torch/SB3: the policy weights are enough
            model = load_policy_weights(cls, path, task, custom or {}, device)
        except Exception:  # noqa: BLE001
            raise RQError(f"cannot load {path} as {name}: {type(exc).__name__}: {exc}") from None
        model.rq_weights_only = f"{type(exc).__name__}: {exc}"
    check_finite_weights(model, path)
    if isinstance(model, PriorCarrier):
        attach_embedded_prior(model, path)
    model.rq_loaded_algo = name
    return model


def check_finite_weights(model, path) -> None:
    """RQError if a network weight of ``model`` is NaN or infinite (a policy that would act on
    garbage: an all-NaN DQN picks action 0 everywhere and evaluates to 0 % without a word)."""
    import torch as th

    for name, tensor in model.policy.state_dict().items():
        if tensor.is_floating_point() and not bool(th.isfinite(tensor).all()):
            raise RQError(
                f"{path}: the weights {name} hold NaN or infinite values; not a usable model"
            )


def load_policy_weights(cls, path, task, custom: dict, device: str = "cpu"):
    """Rebuild ``cls`` for the task's spaces and load only the policy's weights from the zip."""
    import torch as th
    from stable_baselines3.common.save_util import json_to_data
    from stable_baselines3.common.vec_env import DummyVecEnv

    with zipfile.ZipFile(path) as zf:
        data = json_to_data(zf.read("data").decode(), custom_objects=custom)
        weights = th.load(io.BytesIO(zf.read("policy.pth")), map_location=device, weights_only=True)
    env = DummyVecEnv([task.make])
    accepted = set(inspect.signature(cls.__init__).parameters)
    keep = {
        k: data[k]
        for k in ("alpha", "alpha_hat", "omega_prime", "use_sde")
        if k in data and k in accepted
    }
    model = cls(
        "MlpPolicy", env, device=device, policy_kwargs=data.get("policy_kwargs") or {}, **keep
    )
    model.policy.load_state_dict(weights)
    return model


# ---- priors ----------------------------------------------------------------------------------
def attach_embedded_prior(model, path) -> None:
    """Restore the prior stored in ``path`` (``rq_prior.zip``) after checking its sha256."""
    model.prior, model._prior_blob = None, None
    found = read_embedded_prior(path)
    if found is None:
        return
    blob, meta = found
    digest = hashlib.sha256(blob).hexdigest()
    if meta.get("sha256") != digest:
        raise RQError(
            f"{path}: the embedded prior's sha256 {digest[:12]}... does not match the recorded "
            f"{str(meta.get('sha256'))[:12]}...; the file was altered, refusing to use it"
        )
    try:
        model.prior = prior_from_bytes(
            blob,
            meta["algo"],
            temperature=meta.get("temperature"),
            std=meta.get("std"),
            obs_space=model.observation_space,
            act_space=model.action_space,
            device=str(model.device),
            obs_norm=meta.get("obs_norm"),
        )
    except RQError as exc:
        raise RQError(f"{path}: its embedded prior: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - a prior of another shape or family than the model
        raise RQError(
            f"{path}: its embedded prior ({meta['algo']}) does not fit the model "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    model._prior_blob = blob


def prior_from_bytes(
    blob: bytes,
    algo: str,
    temperature=None,
    std=None,
    obs_space=None,
    act_space=None,
    device: str = "cpu",
    obs_norm: dict | None = None,
) -> PriorPolicy:
    """Re-create a prior stored inside a customized zip (``obs_norm``: its VecNormalize stats)."""
    if algo not in ALGOS:
        raise RQError(f"embedded prior of unknown algorithm '{algo}'")
    cls = ALGOS[algo]
    data = read_zip_data(blob)
    custom = safe_replacements(data, cls, obs_space, act_space, "embedded prior")
    model = cls.load(io.BytesIO(blob), device=device, custom_objects=custom)
    if isinstance(model, PriorCarrier):
        attach_embedded_prior(model, io.BytesIO(blob).getvalue())
    model.rq_loaded_algo = algo
    norm = ObsNormalizer.from_dict(obs_norm, source="embedded") if obs_norm else None
    return PriorPolicy(
        model, algo, temperature=temperature, std=std, obs_norm=norm, source="embedded"
    )


def load_prior(
    path: str | Path,
    task=None,
    temperature: float | None = None,
    std: float | None = None,
    algo: str | None = None,
    trust: bool = False,
) -> PriorPolicy:
    """A zip or run directory -> PriorPolicy (space-checked against ``task`` when given), with
    the run's VecNormalize statistics (:func:`rqcli.sources.resolve_source` finds them)."""
    source = resolve_source(path)
    model = load_model(source.zip, task=task, algo=algo, trust=trust)
    return PriorPolicy(
        model,
        model.rq_loaded_algo,
        temperature=temperature,
        std=std,
        obs_norm=model_stats(source.stats, model),
        source=str(source.zip),
    )


def model_stats(stats_path, model):
    """The VecNormalize statistics at ``stats_path`` (None: none), checked against the shape
    of ``model``'s observations."""
    norm = read_vecnormalize(stats_path)
    shape = getattr(getattr(model, "observation_space", None), "shape", None)
    if norm is not None and shape is not None and tuple(norm.mean.shape) != tuple(shape):
        raise RQError(
            f"{stats_path} normalizes observations of shape {tuple(norm.mean.shape)}, but the "
            f"model observes {tuple(shape)}; it belongs to another model"
        )
    return norm
