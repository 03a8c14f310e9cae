"""VecNormalize statistics files (``vecnormalize.pkl``), read without running their pickle.

SB3 writes the whole ``VecNormalize`` object with ``pickle``. We read it with a restricted
unpickler: numpy arrays, dtypes and scalars are rebuilt by numpy's own reconstructors, SB3's
``VecNormalize`` / ``RunningMeanStd`` and gym(nasium)'s spaces become inert attribute bags,
and any other global (``os.system``, ``builtins.eval``, ...) is refused. Then only the
numbers are kept: ``obs_rms.mean``/``var``, ``clip_obs``, ``epsilon``, ``norm_obs``.

Where the file is looked for (beside the zip, rl_zoo3's ``<run>/<env_id>/``): :mod:`rqcli.sources`.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from rqcli.errors import RQError
from rqcli.normalization import ObsNormalizer
from rqcli.safe_read import read_bytes

MAX_STATS_BYTES = 64 * 1024 * 1024  # a VecNormalize pickle of Humanoid is ~20 kB

STATS_FILE = "vecnormalize.pkl"


class _Bag:
    """Stand-in for an allowed class: keeps the pickled state as attributes, runs nothing."""

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state: Any) -> None:
        parts = state if isinstance(state, tuple) else (state,)  # (dict, slots) or a dict
        for part in parts:
            if isinstance(part, dict):
                self.__dict__.update({k: v for k, v in part.items() if isinstance(k, str)})


def _numpy_globals() -> dict[tuple[str, str], Any]:
    from numpy._core import multiarray

    out: dict[tuple[str, str], Any] = {}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "_reconstruct")] = multiarray._reconstruct
        out[(mod, "scalar")] = multiarray.scalar
    for mod in ("numpy", "numpy.core.numeric", "numpy._core.numeric"):
        out[(mod, "ndarray")] = np.ndarray
        out[(mod, "dtype")] = np.dtype
    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        out[(mod, "_frombuffer")] = _frombuffer
    return out


def _frombuffer(buf, dtype, shape, order):
    return np.frombuffer(buf, dtype=dtype).reshape(shape, order=order).copy()


_BAG_MODULES = ("stable_baselines3.", "gym.", "gymnasium.")
_SAFE_BUILTINS = {("builtins", n) for n in ("object", "dict", "list", "tuple", "set", "frozenset")}
_SAFE_BUILTINS |= {("collections", "OrderedDict"), ("collections", "deque")}


class _StatsUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        allowed = _numpy_globals()
        if (module, name) in allowed:
            return allowed[(module, name)]
        if (module, name) in _SAFE_BUILTINS:
            import builtins
            import collections

            return getattr(builtins if module == "builtins" else collections, name)
        if (module, name) in {("copyreg", "_reconstructor"), ("copy_reg", "_reconstructor")}:
            return _reconstructor
        if module.startswith(_BAG_MODULES) and name[:1].isupper():
            return _Bag
        if module.startswith(("numpy.random", "gym.", "gymnasium.")):
            return _inert  # a space's random generator: rebuilt as an inert bag, never used
        if module.startswith("numpy.dtypes") and name.endswith("DType"):
            return _dtype_class(name)
        raise pickle.UnpicklingError(f"global {module}.{name} is not allowed in a statistics file")


def _inert(*args, **kwargs) -> _Bag:
    return _Bag()


def _dtype_class(name: str):
    import numpy.dtypes as dtypes

    cls = getattr(dtypes, name, None)
    if cls is None:
        raise pickle.UnpicklingError(f"unknown numpy dtype class {name}")
    return cls


def _reconstructor(cls, base, state):
    if cls is not _Bag:
        raise pickle.UnpicklingError("copyreg reconstruction of a non-allowed class")
    obj = _Bag()
    if state is not None:
        obj.__setstate__(state)
    return obj


def read_vecnormalize(path: str | Path | None) -> ObsNormalizer | None:
    """The observation statistics of a ``vecnormalize.pkl`` (None: no file or ``norm_obs`` off)."""
    if path is None:
        return None
    path = Path(path)
    raw = read_bytes(path, "VecNormalize statistics", limit=MAX_STATS_BYTES)
    try:
        obj = _StatsUnpickler(io.BytesIO(raw)).load()
    except (pickle.UnpicklingError, EOFError, AttributeError, TypeError, ValueError) as exc:
        raise RQError(f"cannot read {path} as VecNormalize statistics: {exc}") from None
    except (MemoryError, OverflowError, RecursionError, IndexError, KeyError) as exc:
        raise RQError(
            f"cannot read {path} as VecNormalize statistics ({type(exc).__name__})"
        ) from None
    if not getattr(obj, "norm_obs", True):
        return None
    rms = getattr(obj, "obs_rms", None)
    mean, var = getattr(rms, "mean", None), getattr(rms, "var", None)
    if not isinstance(mean, np.ndarray) or not isinstance(var, np.ndarray):
        raise RQError(f"{path} holds no observation statistics (obs_rms.mean / obs_rms.var)")
    if mean.dtype.kind not in "biuf" or var.dtype.kind not in "biuf":
        raise RQError(f"{path}: obs_rms.mean / var hold {mean.dtype} / {var.dtype}, not numbers")
    return ObsNormalizer(  # every field is checked there (finite, var >= 0, shapes, clip_obs)
        mean=mean.astype(np.float64),
        var=var.astype(np.float64),
        clip_obs=getattr(obj, "clip_obs", 10.0),
        epsilon=getattr(obj, "epsilon", 1e-8),
        source=str(path),
    )
