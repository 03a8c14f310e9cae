"""Models that need their prior at run time carry it inside their own zip.

``save`` writes the usual SB3 zip and adds ``rq_prior.zip`` (the prior's own zip, verbatim)
and ``rq_prior.json`` (its algorithm, temperature/std and sha256 content hash); ``load``
restores the prior, so a customized ``model.zip`` is self-contained for ``rq eval``.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from rqcli.priors import PriorPolicy, prior_from_bytes


class PriorCarrier:
    prior: PriorPolicy | None
    _prior_blob: bytes | None = None

    def set_prior(self, prior: PriorPolicy, blob: bytes | None = None) -> None:
        self.prior = prior
        if blob is None and prior.source and Path(prior.source).exists():
            blob = Path(prior.source).read_bytes()
        self._prior_blob = blob

    @property
    def prior_hash(self) -> str | None:
        return hashlib.sha256(self._prior_blob).hexdigest() if self._prior_blob else None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "prior", "_prior_blob"]

    def save(self, path, exclude=None, include=None) -> None:
        super().save(path, exclude=exclude, include=include)
        if self._prior_blob is None or not isinstance(path, str | Path):
            return
        path = Path(path)
        if path.suffix != ".zip":
            path = path.with_suffix(".zip")
        rms = self.prior.obs_rms
        meta = {
            "algo": self.prior.algo,
            "temperature": getattr(self.prior, "temperature", None),
            "std": self.prior.std,
            "sha256": self.prior_hash,
            "obs_norm": None
            if rms is None
            else {
                "mean": np.asarray(rms.mean).tolist(),
                "var": np.asarray(rms.var).tolist(),
                "clip_obs": self.prior.clip_obs,
            },
        }
        with zipfile.ZipFile(path, "a") as zf:
            zf.writestr("rq_prior.zip", self._prior_blob)
            zf.writestr("rq_prior.json", json.dumps(meta))

    @classmethod
    def load(cls, path, env=None, device="auto", custom_objects=None, **kwargs):
        model = super().load(path, env=env, device=device, custom_objects=custom_objects, **kwargs)
        if isinstance(path, str | Path):
            attach_embedded_prior(model, path)
        return model


def attach_embedded_prior(model, path) -> None:
    """Restore the prior stored in ``path`` (``rq_prior.zip``) onto a loaded model."""
    model.prior, model._prior_blob = None, None
    with zipfile.ZipFile(path) as zf:
        if "rq_prior.zip" not in zf.namelist():
            return
        blob = zf.read("rq_prior.zip")
        meta = json.loads(zf.read("rq_prior.json"))
    model.prior = prior_from_bytes(
        blob,
        meta["algo"],
        temperature=meta.get("temperature"),
        std=meta.get("std"),
        obs_space=model.observation_space,
        act_space=model.action_space,
        device=str(model.device),
        obs_norm=meta.get("obs_norm"),
    )
    model._prior_blob = blob


def read_embedded_prior_meta(path) -> dict | None:
    with zipfile.ZipFile(path) as zf:
        if "rq_prior.json" not in zf.namelist():
            return None
        return json.loads(zf.read("rq_prior.json"))


def embedded_prior_bytes(path) -> bytes | None:
    with zipfile.ZipFile(path) as zf:
        return zf.read("rq_prior.zip") if "rq_prior.zip" in zf.namelist() else None


__all__ = ["PriorCarrier", "read_embedded_prior_meta", "embedded_prior_bytes", "io"]
