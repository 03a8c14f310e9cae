"""Checks of the integer settings every command takes (seeds, counts), done by the library
functions themselves so a notebook gets the same one-line :class:`RQError` as the CLI."""

from __future__ import annotations

from typing import Any

import numpy as np

from rqcli.errors import RQError

# np.random.seed (which SB3's set_random_seed calls) takes seeds below 2**32; episode i of a
# run is seeded seed + i, so seeds stop at 2**31 - 1 to leave room for the offsets.
MAX_SEED = 2**31 - 1
# Counts (episodes, steps, samples, ...) above this are typos, not requests.
MAX_COUNT = 10**12


def is_int(x: Any) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def check_seed(seed: Any, flag: str = "--seed") -> int:
    """A seed in [0, 2**31 - 1]."""
    if not is_int(seed) or not 0 <= seed <= MAX_SEED:
        raise RQError(f"{flag} must be an integer in [0, {MAX_SEED}], got {seed!r}")
    return int(seed)


def check_count(value: Any, flag: str, minimum: int = 1, maximum: int = MAX_COUNT) -> int:
    """An integer count in [minimum, maximum] (e.g. --episodes >= 1)."""
    if not is_int(value) or not minimum <= value <= maximum:
        raise RQError(f"{flag} must be an integer in [{minimum}, {maximum}], got {value!r}")
    return int(value)


def check_optional_count(value: Any, flag: str, minimum: int = 1) -> int | None:
    """None, or a count as :func:`check_count` checks it."""
    return None if value is None else check_count(value, flag, minimum)


def _finite_number(value: Any) -> bool:
    return (
        isinstance(value, int | float | np.number)
        and not isinstance(value, bool)
        and bool(np.isfinite(value))
    )


def check_run_record(config: dict[str, Any], where: str) -> None:
    """The fields of a run's ``config.yaml`` that resuming uses, checked before any is used:
    a record edited by hand (or by an attacker) is refused with one line, not half-run."""

    def bad(key: str, want: str) -> RQError:
        return RQError(f"{where}: '{key}' must be {want}, got {config.get(key)!r}; not resumable")

    missing = [k for k in ("task", "algo", "seed", "timesteps") if k not in config]
    if missing:
        raise RQError(f"{where} lacks {', '.join(missing)}: not a resumable run")

    for key in ("task", "algo"):
        if not isinstance(config.get(key), str) or not config[key]:
            raise bad(key, "a name")
    if not is_int(config.get("seed")) or not 0 <= config["seed"] <= MAX_SEED:
        raise bad("seed", f"an integer in [0, {MAX_SEED}]")
    if not is_int(config.get("timesteps")) or not 1 <= config["timesteps"] <= MAX_COUNT:
        raise bad("timesteps", "a positive integer")
    omega = config.get("omega")
    if omega is not None and not (_finite_number(omega) and omega >= 0):
        raise bad("omega", "a finite number >= 0")
    every = config.get("checkpoint_every")
    if every is not None and not (is_int(every) and every >= 1):
        raise bad("checkpoint_every", "a positive integer")
    if config.get("channel", "basic") not in ("basic", "addon", "total"):
        raise bad("channel", "basic, addon or total")
    hp = config.get("hyperparams") or {}
    if not isinstance(hp, dict):
        raise bad("hyperparams", "a mapping")
    n_envs = hp.get("n_envs", 1)
    if not is_int(n_envs) or not 1 <= n_envs <= 4096:
        raise RQError(
            f"{where}: hyperparams n_envs must be an integer in [1, 4096], got {n_envs!r}"
        )
    offset = hp.get("addon_offset")
    if offset is not None and not _finite_number(offset):
        raise RQError(f"{where}: hyperparams addon_offset must be a finite number, got {offset!r}")


def split_list(text: str, flag: str) -> list[str]:
    """``"a,b,c"`` -> ["a", "b", "c"]; an empty item or a repeated one is refused (a typo that
    would otherwise be dropped or run twice)."""
    items = [item.strip() for item in str(text).split(",")]
    if any(not item for item in items):
        raise RQError(f"{flag} has an empty item in {text!r}; separate values by single commas")
    check_unique(items, flag)
    return items


def check_unique(items: list[Any], flag: str) -> None:
    """RQError naming the first value ``items`` holds twice."""
    seen: list[Any] = []
    for item in items:
        if item in seen:
            raise RQError(f"{flag} lists {item!r} twice; give each value once")
        seen.append(item)


def parse_int_list(text: str, flag: str) -> list[int]:
    """``"0,1,2"`` -> [0, 1, 2] (each a seed), refusing empty, repeated or non-integer items."""
    try:
        values = [int(x) for x in split_list(text, flag)]
    except ValueError:
        raise RQError(f"{flag} expects comma-separated integers like 0,1,2, got {text!r}") from None
    check_unique(values, flag)
    return [check_seed(v, flag) for v in values]
