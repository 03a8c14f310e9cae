"""Replay buffers saved as plain arrays (``replay_buffer.npz``), never as pickles.

SB3's ``save_replay_buffer`` pickles the whole buffer object, and loading a pickle runs
whatever it names: a checkpoint directory copied from elsewhere could run code on
``--resume``. rq writes the buffer's arrays and its position instead and reads them back with
``allow_pickle=False`` into the buffer the freshly built model already has, checking every
shape and dtype against it.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from rqcli.errors import RQError
from rqcli.io_utils import atomic_output

BUFFER_FILE = "replay_buffer.npz"
# the arrays of SB3's ReplayBuffer, in its (buffer_size, n_envs, ...) layout
_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _filled(rb) -> int:
    return int(rb.buffer_size if rb.full else rb.pos)


def save_replay_buffer(rb, path: str | Path) -> None:
    """Write the filled rows of ``rb`` (a ReplayBuffer) and its position to ``path``."""
    n = _filled(rb)
    arrays = {
        name: getattr(rb, name)[:n] for name in _ARRAYS if getattr(rb, name, None) is not None
    }
    meta = np.array([rb.pos, int(rb.full), rb.buffer_size, rb.n_envs], dtype=np.int64)
    with atomic_output(Path(path)) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, _meta=meta, **arrays)


def load_replay_buffer(rb, path: str | Path) -> None:
    """Fill ``rb`` (the model's own, empty ReplayBuffer) from ``path``; an RQError names what
    does not match. A buffer with a log-pi cache (:mod:`rqcli.algos.residual_dqn`) recomputes
    the cache for every loaded row."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise RQError(f"cannot read the replay buffer {path}: {exc}") from None
    meta = stored.pop("_meta", None)
    if meta is None or meta.shape != (4,):
        raise RQError(f"{path} is not an rq replay buffer (no position record)")
    pos, full, size, n_envs = (int(x) for x in meta)
    if not 0 <= pos <= size or full not in (0, 1):
        raise RQError(f"{path} records position {pos} (full={full}) in a buffer of {size}: damaged")
    if (size, n_envs) != (rb.buffer_size, rb.n_envs):
        raise RQError(
            f"{path} holds a buffer of {size} x {n_envs} envs; the run's model has "
            f"{rb.buffer_size} x {rb.n_envs}"
        )
    n = size if full else pos
    for name in _ARRAYS:
        target = getattr(rb, name, None)
        if target is None:
            continue
        got = stored.get(name)
        want = (n, *target.shape[1:])
        if got is None or got.shape != want or got.dtype != target.dtype:
            found = "missing" if got is None else f"{got.dtype}{list(got.shape)}"
            raise RQError(f"{path}: '{name}' is {found}, expected {target.dtype}{list(want)}")
        target[:n] = got
    rb.pos, rb.full = pos, bool(full)
    if hasattr(rb, "_pending"):  # the log-pi cache: recomputed for the loaded rows
        rb.next_log_pi = None
        rb._pending = list(range(n))
