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


@dataclass(frozen=True)
class ObsNormalizer:
    """VecNormalize's observation statistics: running ``mean``/``var``, ``clip_obs``, ``epsilon``."""

    mean: np.ndarray
    var: np.ndarray
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    source: str = ""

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
        return cls(
            mean=np.asarray(d["mean"], dtype=np.float64),
            var=np.asarray(d["var"], dtype=np.float64),
            clip_obs=float(d.get("clip_obs", 10.0)),
            epsilon=float(d.get("epsilon", 1e-8)),
            source=source,
        )
