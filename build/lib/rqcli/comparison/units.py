"""The units of work of a comparison (method x seed) and what makes a finished one reusable.

A unit is one row of work: the prior (no seed), one trained method at one seed, or the planner
(no seed). Each writes ``<out>/runs/<unit>/eval.json`` with two fingerprints: the training
settings (trained units only) and the evaluation settings. On a rerun a unit whose
``eval.json`` carries the current fingerprints is reused; one with other evaluation settings
is evaluated again; one with other training settings is an error (:func:`mismatch_message`),
so that trained models are never deleted silently.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rqcli.comparison.methods import EVAL_SEED, METHOD_LABELS, TRAINED_METHODS
from rqcli.errors import RQError
from rqcli.io_utils import json_ready


@dataclass(frozen=True)
class Unit:
    """One (method, seed) of the comparison and its run directory."""

    method: str
    seed: int | None  # None: prior / mcts (no training seed)
    dir: Path

    @property
    def trained(self) -> bool:
        return self.method in TRAINED_METHODS

    @property
    def name(self) -> str:
        label = METHOD_LABELS.get(self.method, self.method)
        return label if self.seed is None else f"{label} seed {self.seed}"


def make_units(methods: Sequence[str], seeds: Sequence[int], runs: Path) -> list[Unit]:
    """Prior first, then the trained methods seed by seed (a whole comparison per seed), MCTS last."""
    units = [Unit("prior", None, runs / "prior")] if "prior" in methods else []
    for s in seeds:
        units += [Unit(m, s, runs / f"{m}_{s}") for m in methods if m in TRAINED_METHODS]
    if "mcts" in methods:
        units.append(Unit("mcts", None, runs / "mcts"))
    return units


@dataclass(frozen=True)
class Fingerprints:
    """The settings a unit's results depend on, split into training and evaluation.

    Training (trained units): task, prior and add-on hashes, budget, ``hp``, omega',
    alpha_hat, prior temperature, method and seed. Evaluation: task, add-on hash, episodes,
    evaluation seed, deterministic actions; plus the prior hash for the prior, and the prior
    hash, temperature and MCTS settings for the planner.
    """

    train_base: Mapping[str, Any]
    eval_base: Mapping[str, Any]
    prior_sha256: str
    prior_temperature: float | None
    mcts: Mapping[str, Any] | None

    def of(self, unit: Unit) -> tuple[dict | None, dict]:
        """(training fingerprint or None, evaluation fingerprint) of ``unit``."""
        if unit.trained:
            return {**self.train_base, "method": unit.method, "seed": unit.seed}, dict(
                self.eval_base
            )
        if unit.method == "prior":
            return None, {**self.eval_base, "prior_sha256": self.prior_sha256}
        return None, {
            **self.eval_base,
            "prior_sha256": self.prior_sha256,
            "prior_temperature": self.prior_temperature,
            "mcts": self.mcts,
        }


def make_fingerprints(
    task_name: str,
    prior_sha256: str,
    addon_sha256: str,
    train_settings: Mapping[str, Any],
    episodes: int,
    mcts: Mapping[str, Any] | None,
) -> Fingerprints:
    """``train_settings``: timesteps, hp, omega_prime, alpha_hat, prior_temperature (as given)."""
    train_base = {
        "task": task_name,
        "prior_sha256": prior_sha256,
        "addon_sha256": addon_sha256,
        **{
            k: train_settings[k]
            for k in ("timesteps", "hp", "omega_prime", "alpha_hat", "prior_temperature")
        },
    }
    eval_base = {
        "task": task_name,
        "addon_sha256": addon_sha256,
        "episodes": episodes,
        "eval_seed": EVAL_SEED,
        "deterministic": True,
    }
    return Fingerprints(
        train_base, eval_base, prior_sha256, train_settings["prior_temperature"], mcts
    )


def split_finished(
    units: Sequence[Unit], fingerprints: Fingerprints, out: Path
) -> tuple[dict[Unit, dict], list[Unit]]:
    """(finished units -> their eval.json record, units still to run), in ``units`` order.

    A unit is finished when its ``eval.json`` has the current evaluation fingerprint (and,
    trained, the current training fingerprint). A trained unit whose recorded training
    fingerprint differs raises :class:`RQError`: its model is kept, the user picks another ``out``.
    """
    done: dict[Unit, dict] = {}
    todo: list[Unit] = []
    for unit in units:
        train_fp, eval_fp = fingerprints.of(unit)
        record = read_json(unit.dir / "eval.json")
        if record is not None:
            recorded = record.get("train_fingerprint")
            if train_fp is not None and not same(recorded, train_fp):
                raise RQError(mismatch_message(unit, recorded or {}, train_fp, out))
            if same(record.get("eval_fingerprint"), eval_fp):
                done[unit] = record
                continue
        todo.append(unit)
    return done, todo


def mismatch_message(unit: Unit, old: Mapping, new: Mapping, out: Path) -> str:
    """The one-line error for a run dir trained with other settings (names the keys that differ)."""
    keys = differing_keys(old, new)
    return (
        f"{unit.dir} was trained with other settings ({', '.join(keys) or 'unknown'} differ); "
        f"use another --out than {out} or delete that run directory"
    )


def read_json(path: Path) -> dict | None:
    """The JSON in ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def same(a: Any, b: Any) -> bool:
    """Equal once both are JSON values (tuples as lists, paths as strings, ...)."""
    return json_ready(a) == json_ready(b)


def differing_keys(a: Mapping, b: Mapping) -> list[str]:
    """The keys, sorted, whose values differ between ``a`` and ``b`` (missing counts as None)."""
    keys = sorted(set(a) | set(b))
    return [k for k in keys if not same(a.get(k), b.get(k))]
