"""Demonstrations on disk, read as data: imitation's formats without running any pickle.

imitation's own loader (``imitation.data.serialize.load``) calls ``np.load(allow_pickle=True)``
(so a ``.pkl`` or an ``.npz`` with an object array runs code) and decodes every step's
``infos`` with ``jsonpickle`` (so a ``py/reduce`` entry runs code). rq reads the same files
itself and never decodes either:

- a directory (what ``rq demos`` and ``imitation.data.serialize.save`` write: a HuggingFace
  dataset of columns ``obs``, ``acts``, ``infos``, ``terminal``, ``rews``): the Arrow columns
  are read; ``infos`` is not (the trajectories get ``infos=None``; no rq method uses them);
- an ``.npz`` (imitation's older format: ``obs``, ``acts``, ``indices``, ``terminal``,
  ``rews``) read with ``allow_pickle=False``; ``infos`` (an object array there) is skipped;
- a ``.pkl`` is refused: a pickle is code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rqcli.errors import RQError
from rqcli.run_dirs import check_new_output

COLUMNS = ("obs", "acts", "terminal", "rews")
NPZ_KEYS = ("obs", "acts", "indices", "terminal", "rews")

__all__ = ["load_demos", "save_demos"]


def _trajectory(obs: Any, acts: Any, terminal: Any, rews: Any, where: str):
    from imitation.data.types import TrajectoryWithRew

    obs, acts, rews = np.asarray(obs), np.asarray(acts), np.asarray(rews, dtype=np.float32)
    for name, arr in (("obs", obs), ("acts", acts), ("rews", rews)):
        if arr.dtype.kind not in "biuf":
            raise RQError(f"demonstrations {where}: '{name}' holds {arr.dtype}, not numbers")
        if arr.size and not np.all(np.isfinite(arr.astype(np.float64))):
            raise RQError(f"demonstrations {where}: '{name}' holds NaN or infinite values")
    if len(acts) == 0 or len(obs) != len(acts) + 1 or len(rews) != len(acts):
        raise RQError(
            f"demonstrations {where}: a trajectory needs n actions, n rewards and n + 1 "
            f"observations (found {len(acts)}, {len(rews)}, {len(obs)})"
        )
    try:
        return TrajectoryWithRew(obs=obs, acts=acts, infos=None, terminal=bool(terminal), rews=rews)
    except (ValueError, TypeError) as exc:
        raise RQError(f"demonstrations {where}: {exc}") from None


def _load_dataset_dir(p: Path) -> list:
    import datasets

    datasets.disable_progress_bars()
    try:
        ds = datasets.load_from_disk(str(p))
    except Exception as exc:  # noqa: BLE001 - any malformed dataset directory
        raise RQError(
            f"cannot read demonstrations {p} as a dataset directory ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    if not isinstance(ds, datasets.Dataset):
        raise RQError(f"demonstrations {p} hold several datasets; give one dataset directory")
    missing = [c for c in COLUMNS if c not in ds.column_names]
    if missing:
        raise RQError(f"demonstrations {p} have no column(s) {missing}; found {ds.column_names}")
    try:
        columns = ds.select_columns(list(COLUMNS)).with_format("numpy")
        return [
            _trajectory(row["obs"], row["acts"], row["terminal"], row["rews"], f"{p} row {i}")
            for i, row in enumerate(columns)
        ]
    except RQError:
        raise
    except Exception as exc:  # noqa: BLE001 - arrays of the wrong kinds
        raise RQError(f"cannot read demonstrations {p}: {type(exc).__name__}: {exc}") from None


def _load_npz(p: Path) -> list:
    try:
        with np.load(p, allow_pickle=False) as data:
            missing = [k for k in NPZ_KEYS if k not in data.files]
            if missing:
                raise RQError(f"demonstrations {p} have no array(s) {missing}; found {data.files}")
            obs, acts, idx = data["obs"], data["acts"], data["indices"]
            terminal, rews = data["terminal"], data["rews"]
    except RQError:
        raise
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise RQError(
                f"demonstrations {p} hold an object array (a pickle); rq reads only numeric arrays"
            ) from None
        raise RQError(f"cannot read demonstrations {p}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - not a zip, truncated, ...
        raise RQError(f"cannot read demonstrations {p}: {type(exc).__name__}: {exc}") from None
    if idx.dtype.kind not in "iu" or idx.ndim != 1 or np.any(np.diff(idx) < 0):
        raise RQError(f"demonstrations {p}: 'indices' must be increasing integers")
    n = len(idx) + 1
    if len(terminal) != n or (len(idx) and (idx[0] < 0 or idx[-1] > len(acts))):
        raise RQError(f"demonstrations {p}: 'indices' and 'terminal' do not match the arrays")
    return [
        _trajectory(o, a, t, r, f"{p} trajectory {i}")
        for i, (o, a, t, r) in enumerate(
            zip(
                np.split(obs, idx + np.arange(len(idx)) + 1),
                np.split(acts, idx),
                terminal,
                np.split(rews, idx),
                strict=True,
            )
        )
    ]


def load_demos(path: str | Path) -> list:
    """Trajectories (imitation's ``TrajectoryWithRew``, ``infos=None``) from ``path``."""
    p = Path(path)
    if not p.exists():
        raise RQError(
            f"demonstrations not found: {path} (make them with `rq demos EXPERT.zip --task T --out DIR`)"
        )
    if p.is_dir():
        trajs = _load_dataset_dir(p)
    elif not p.is_file():
        raise RQError(f"demonstrations {path} are not a file or a directory")
    elif p.suffix.lower() == ".npz":
        trajs = _load_npz(p)
    elif p.suffix.lower() in (".pkl", ".pickle"):
        raise RQError(
            f"demonstrations {path} are a pickle, which rq does not read (it can run code); "
            "save them as a dataset directory (`rq demos`) or an .npz of numeric arrays"
        )
    else:
        raise RQError(f"demonstrations {path}: give a dataset directory (`rq demos`) or an .npz")
    if not trajs:
        raise RQError(f"demonstrations {path} hold no trajectory")
    return trajs


def save_demos(trajs, path: str | Path) -> Path:
    """Write ``trajs`` to the new directory ``path`` (imitation's dataset format), atomically.

    ``path`` must not exist yet (or be an empty directory): nothing already there is replaced.
    """
    import shutil
    import tempfile

    import datasets
    from imitation.data import serialize

    datasets.disable_progress_bars()
    path = Path(path)
    check_new_output(path, "rq demos")
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        serialize.save(scratch / "dataset", trajs)
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()  # the empty directory this command was allowed to fill
        (scratch / "dataset").rename(path)
    except OSError as exc:
        raise RQError(f"cannot write demonstrations to {path}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)  # made by this call only
    return path
