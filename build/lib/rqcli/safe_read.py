"""Reading the files a user or a run hands rq, as data with bounds.

Every text record rq reads (add-on YAML, ``--config``, a run's ``config.yaml``, rl_zoo3's
``args.yml``/``config.yml``, ``state.json``, lock files) goes through here, so that no input
can hang rq, blow up its memory or run code:

- only regular files are read (a FIFO, ``/dev/zero``, a directory or a symlink loop is
  refused with one line), and at most ``limit`` bytes of them;
- YAML is parsed by PyYAML's safe loader (no Python objects), and the parsed value may hold
  at most :data:`MAX_NODES` scalars and containers once aliases are expanded ("billion
  laughs": a 300-byte file whose anchors expand to 10^9 items is refused);
- JSON nested deeper than :data:`MAX_DEPTH` is refused (Python's parser would recurse).
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

import yaml

from rqcli.errors import RQError

MAX_TEXT_BYTES = 4 * 1024 * 1024  # a record or an add-on is a few kB; 4 MiB is generous
MAX_NODES = 200_000  # values in one parsed YAML/JSON document, aliases expanded
MAX_DEPTH = 200  # nesting of one parsed document

__all__ = [
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_TEXT_BYTES",
    "BoundedLoader",
    "check_regular_file",
    "load_json_file",
    "load_yaml_file",
    "load_yaml_text",
    "read_bytes",
    "read_text",
]


def check_regular_file(path: str | Path, what: str) -> Path:
    """``path`` if it is a regular file (symlinks followed), else RQError with one line."""
    p = Path(path)
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        raise RQError(f"{what} not found: {path}") from None
    except OSError as exc:  # a symlink loop, a name too long, permission
        raise RQError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise RQError(f"{what} {path} is a directory, not a file")
    if not stat.S_ISREG(mode):
        raise RQError(
            f"{what} {path} is not a regular file (a device, FIFO or socket); give a file"
        )
    return p


def read_bytes(path: str | Path, what: str, limit: int = MAX_TEXT_BYTES) -> bytes:
    """At most ``limit`` bytes of a regular file, or RQError (larger files are refused)."""
    p = check_regular_file(path, what)
    try:
        with open(p, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise RQError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise RQError(f"{what} {path} is larger than {limit // 1024} KiB; is it the right file?")
    return data


def read_text(path: str | Path, what: str, limit: int = MAX_TEXT_BYTES) -> str:
    """A regular file's UTF-8 text (bounded by ``limit`` bytes), or RQError."""
    data = read_bytes(path, what, limit)
    if b"\x00" in data:
        raise RQError(f"{what} {path} is a binary file, not text")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise RQError(f"{what} {path} is not UTF-8 text") from None


def _check_size(value: Any, what: str) -> None:
    """Count the values of a parsed document (aliases expanded), refusing past the bounds."""
    count = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise RQError(f"{what} expands to more than {MAX_NODES} values (YAML aliases?)")
        if depth > MAX_DEPTH:
            raise RQError(f"{what} is nested more than {MAX_DEPTH} levels deep")
        if isinstance(item, dict):
            stack.extend((v, depth + 1) for kv in item.items() for v in kv)
        elif isinstance(item, list | tuple | set):
            stack.extend((v, depth + 1) for v in item)


class BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing more than a few hundred aliases while composing."""

    max_aliases = 500

    def compose_node(self, parent, index):  # noqa: D401 - PyYAML's hook
        if self.check_event(yaml.AliasEvent):
            self._aliases = getattr(self, "_aliases", 0) + 1
            if self._aliases > self.max_aliases:
                raise yaml.YAMLError(f"more than {self.max_aliases} aliases")
        return super().compose_node(parent, index)


def load_yaml_text(text: str, what: str, loader: type[BoundedLoader] | None = None) -> Any:
    """``text`` parsed as YAML data (never Python objects), bounded, or RQError. ``loader``: a
    subclass of :class:`BoundedLoader` with extra safe constructors (rl_zoo3's OrderedDict)."""
    try:
        value = yaml.load(text, Loader=loader or BoundedLoader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).strip().splitlines()[0]
        raise RQError(f"malformed YAML in {what}{where}: {problem}") from None
    except RecursionError:
        raise RQError(f"{what} is nested too deeply") from None
    _check_size(value, what)
    return value


def load_yaml_file(path: str | Path, what: str, loader: type[BoundedLoader] | None = None) -> Any:
    """A regular, bounded YAML file parsed as data, or RQError."""
    return load_yaml_text(read_text(path, what), f"{what} {path}", loader)


def load_json_file(path: str | Path, what: str) -> Any:
    """A regular, bounded JSON file, or RQError (invalid, too deep, too large)."""
    text = read_text(path, what)
    try:
        value = json.loads(text)
    except (json.JSONDecodeError, ValueError) as exc:
        raise RQError(f"{what} {path} is not valid JSON ({exc})") from None
    except RecursionError:
        raise RQError(f"{what} {path} is nested too deeply") from None
    _check_size(value, f"{what} {path}")
    return value
