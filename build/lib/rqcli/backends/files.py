"""Run directories as bytes: what a backend without shared storage moves between nodes.

- :func:`collect_files` reads a worker's run directory into ``{relative path: bytes}``
  (``checkpoints/`` left out: a finished run never resumes, and the replay buffer in it is
  most of the bytes);
- :func:`relocate` rewrites the worker's paths in text files (and records) to the driver's;
- :func:`install_files` writes them into the driver's run directory atomically: a sibling
  temporary directory is filled, then swapped in with ``os.replace`` (a reader sees the old
  directory or the new one, never a mix);
- :func:`materialize_inputs` gives a worker the input files (prior zip, add-on) it lacks,
  cached by sha256.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rqcli.io_utils import atomic_output

SKIP_DIRS = ("checkpoints",)
SKIP_NAMES = (".rq.lock",)  # a run's lock (rqcli.runs.LOCK_NAME) names the worker's pid and host
TEXT_SUFFIXES = (".json", ".yaml", ".yml", ".txt", ".csv", ".md")
_HASHES: dict[tuple[str, int, int], str] = {}  # (path, size, mtime_ns) -> sha256, per process


def scratch_root() -> Path:
    """Where workers without shared storage write (``RQ_SCRATCH`` overrides the temp dir)."""
    return Path(os.environ.get("RQ_SCRATCH") or tempfile.gettempdir()) / "rq-units"


def collect_files(root: Path, skip: tuple[str, ...] = SKIP_DIRS) -> dict[str, bytes]:
    """Every file under ``root`` as ``{posix relative path: bytes}``, ``skip`` dirs left out."""
    out: dict[str, bytes] = {}
    if not root.is_dir():
        return out
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if rel.parts[0] in skip or path.name in SKIP_NAMES or not path.is_file():
            continue
        out[rel.as_posix()] = path.read_bytes()
    return out


def _replace_all(text: str, mapping: Mapping[str, str]) -> str:
    for old in sorted(mapping, key=len, reverse=True):  # longest first: nested paths
        if old and old != mapping[old]:
            text = text.replace(old, mapping[old])
    return text


def relocate(files: dict[str, bytes], mapping: Mapping[str, str]) -> dict[str, bytes]:
    """``files`` with each ``old -> new`` path rewritten inside its text files."""
    if not any(k != v for k, v in mapping.items()):
        return files
    out = {}
    for rel, data in files.items():
        if rel.endswith(TEXT_SUFFIXES):
            try:
                data = _replace_all(data.decode("utf-8"), mapping).encode("utf-8")
            except UnicodeDecodeError:
                pass
        out[rel] = data
    return out


def relocate_record(record: Any, mapping: Mapping[str, str]) -> Any:
    """A JSON-able record with the same path rewriting (done on its JSON text)."""
    if not any(k != v for k, v in mapping.items()):
        return record
    # json.dumps escapes only quotes, backslashes and control characters: paths survive
    text = json.dumps(record, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    return json.loads(_replace_all(text, mapping))


def unpack_files(root: Path, files: Mapping[str, bytes]) -> None:
    """Write ``files`` under ``root`` (a worker's scratch dir), plain writes."""
    for rel, data in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def install_files(run_dir: Path, files: Mapping[str, bytes]) -> None:
    """Make ``run_dir`` hold exactly ``files``: fill a sibling temp dir, then swap it in."""
    run_dir = Path(run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=run_dir.parent, prefix=f".{run_dir.name}.incoming."))
    old = None
    try:
        unpack_files(tmp, files)
        os.chmod(tmp, 0o777 & ~_umask())
        if run_dir.exists():
            old = Path(tempfile.mkdtemp(dir=run_dir.parent, prefix=f".{run_dir.name}.old."))
            os.replace(run_dir, old / run_dir.name)
        os.replace(tmp, run_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not run_dir.exists():
            os.replace(old / run_dir.name, run_dir)  # put the old one back
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def sha256_of(path: str | os.PathLike) -> str | None:
    """The file's sha256 (cached per process by size and mtime), None if it is not a file."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        return None
    if not p.is_file():
        return None
    key = (str(p), st.st_size, st.st_mtime_ns)
    if key not in _HASHES:
        _HASHES[key] = hashlib.sha256(p.read_bytes()).hexdigest()
    return _HASHES[key]


def read_inputs(inputs: list[tuple[str, str]]) -> dict[str, bytes]:
    """``{sha256: bytes}`` of the driver's input files (each file once)."""
    return {sha: Path(path).read_bytes() for path, sha in dict(inputs).items()}


def materialize_inputs(
    wanted: list[tuple[str, str, str]], blobs: Mapping[str, bytes] | None
) -> dict[str, str]:
    """``{name: local path}`` for ``(name, absolute path, sha256)`` as the driver has them:
    the driver's file where this node sees it with the same sha256 (shared storage), else a
    copy from ``blobs`` under ``<scratch>/inputs/<sha256>/<file name>``."""
    out: dict[str, str] = {}
    for name, path, sha in wanted:
        if sha256_of(path) == sha:
            out[name] = path
            continue
        if not blobs or sha not in blobs:
            raise FileNotFoundError(f"{name} (sha256 {sha[:12]}) is not on this node")
        local = scratch_root() / "inputs" / sha / Path(path).name
        if sha256_of(local) != sha:
            with atomic_output(local) as tmp:
                tmp.write_bytes(blobs[sha])
        out[name] = str(local)
    return out
