"""Observation normalization (SB3's ``VecNormalize``), as one formula for every consumer.

    obs_n = clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)

``ObsNormalizer`` holds the statistics a model was trained with; the evaluator, the prior's
``log pi`` and the planners all call it, so the formula exists once. Reading the statistics
from a ``vecnormalize.pkl`` (without running its pickle) is :mod:`rqcli.serialization`'s job.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th

from rqcli.errors import RQError


@dataclass(frozen=True)
class ObsNormalizer:
    """VecNormalize's observation statistics: running ``mean``/``var``, ``clip_obs``, ``epsilon``."""

    mean: np.ndarray
    var: np.ndarray
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    source: str = ""

    def __post_init__(self) -> None:
        """Statistics that would give garbage observations are refused (RQError, one line):
        non-numeric, non-finite, negative variances, mismatched shapes, a bad clip/epsilon."""
        where = f"observation statistics{f' of {self.source}' if self.source else ''}"
        mean, var = np.asarray(self.mean), np.asarray(self.var)
        for name, arr in (("mean", mean), ("var", var)):
            if arr.dtype.kind not in "biuf" or arr.ndim != 1 or arr.size == 0 or arr.size > 10**6:
                raise RQError(
                    f"{where}: '{name}' must be a vector of numbers, got {arr.dtype} {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise RQError(f"{where}: '{name}' holds NaN or infinite values")
        if mean.shape != var.shape:
            raise RQError(f"{where}: mean {mean.shape} and var {var.shape} differ in shape")
        if np.any(var < 0):
            raise RQError(f"{where}: 'var' holds negative variances")
        for name, value in (("clip_obs", self.clip_obs), ("epsilon", self.epsilon)):
            ok = isinstance(value, int | float | np.number) and not isinstance(value, bool)
            if not (ok and np.isfinite(value) and value >= 0 and (name == "epsilon" or value > 0)):
                raise RQError(f"{where}: '{name}' must be a finite number > 0, got {value!r}")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Normalize a numpy batch (float32 out, as SB3 feeds its policies)."""
        out = np.clip(
            (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon),
            -self.clip_obs,
            self.clip_obs,
        )
        return out.astype(np.float32)

    def torch(self, obs: th.Tensor) -> th.Tensor:
        """The same formula on a tensor (the prior's log pi on replay-buffer batches)."""
        mean = th.as_tensor(self.mean, dtype=th.float32, device=obs.device)
        std = th.sqrt(th.as_tensor(self.var, dtype=th.float32, device=obs.device) + self.epsilon)
        return th.clamp((obs - mean) / std, -self.clip_obs, self.clip_obs)

    def as_dict(self) -> dict[str, Any]:
        return {
            "mean": np.asarray(self.mean).tolist(),
            "var": np.asarray(self.var).tolist(),
            "clip_obs": float(self.clip_obs),
            "epsilon": float(self.epsilon),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "") -> ObsNormalizer:
        """From :meth:`as_dict`'s form (read from a file: every field checked)."""
        if not isinstance(d, dict) or "mean" not in d or "var" not in d:
            raise RQError(
                f"observation statistics of {source or 'a model'}: not a mapping of mean/var"
            )
        try:
            mean = np.asarray(d["mean"], dtype=np.float64)
            var = np.asarray(d["var"], dtype=np.float64)
        except (TypeError, ValueError):
            raise RQError(
                f"observation statistics of {source or 'a model'}: mean/var are not numbers"
            ) from None
        return cls(
            mean=mean,
            var=var,
            clip_obs=d.get("clip_obs", 10.0),
            epsilon=d.get("epsilon", 1e-8),
            source=source,
        )
