"""Atomic file output: a reader never sees a half-written file.

Every writer goes to a temporary file in the destination's own directory (same file system),
then ``os.replace`` moves it over the destination in one step. On an error the temporary
file is removed and the destination is left as it was.

- ``atomic_write_text(path, text)`` / ``atomic_write_json(path, obj)`` for text,
- ``atomic_output(path)`` (a context manager yielding a temporary path with the same suffix)
  for writers that want a file name, e.g. ``imageio`` or ``Figure.savefig``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_output",
    "atomic_write_json",
    "atomic_write_text",
    "json_ready",
]


def _temp_path(path: Path) -> Path:
    fd, name = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}"
    )
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    The temporary name ends with the destination's suffix, so writers that pick the format
    from the extension (``.gif``, ``.mp4``, ``.png``) work. Parent directories are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_path(path)
    try:
        yield tmp
        # keep the usual permissions of a new file (mkstemp creates it 0600)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (temp file in the same directory, fsync, replace)."""
    path = Path(path)
    with atomic_output(path) as tmp:
        with open(tmp, "w", encoding=encoding, newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    return path


def json_ready(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays as Python values, paths as strings, NaN/inf as None."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy scalar or array
        return json_ready(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def atomic_write_json(path: str | Path, obj: Any, indent: int = 2) -> Path:
    """Write ``obj`` as JSON (numpy values converted, NaN/inf written as null) atomically."""
    text = json.dumps(json_ready(obj), indent=indent, allow_nan=False) + "\n"
    return atomic_write_text(path, text)
