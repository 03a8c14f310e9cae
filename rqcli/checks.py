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
