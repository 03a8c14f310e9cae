"""Models that need their prior at run time carry it inside their own zip.

``save`` writes the usual SB3 zip and adds ``rq_prior.zip`` (the prior's own zip, verbatim)
and ``rq_prior.json`` (its algorithm, temperature/std, observation statistics and sha256
content hash). Restoring the prior is loading, which lives in one place:
:func:`rqcli.serialization.load_model` (``attach_embedded_prior``). A carrier loaded with
plain ``Class.load`` has no prior and says so when it is used.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import math
import zipfile
from pathlib import Path

from rqcli.errors import RQError
from rqcli.priors import PriorPolicy

EMBEDDED_PRIOR = "rq_prior.zip"
EMBEDDED_PRIOR_META = "rq_prior.json"


class PriorCarrier:
    """Mixin for SB3 algorithms that hold a frozen :class:`~rqcli.priors.PriorPolicy`.

    It learns nothing itself: it keeps the prior that gives the learner's ``log pi``
    (docs/method.md, "Where log pi comes from"), its zip bytes (``prior_hash`` is their
    sha256), and writes both into the learner's own zip on :meth:`save`. It has no
    constructor of its own and takes no constructor parameters: the class that mixes it in
    (:class:`~rqcli.algos.residual_dqn.ResidualSoftDQN`,
    :class:`~rqcli.algos.residual_sac.ResidualSAC`, the baselines of
    :mod:`rqcli.algos.prior_baselines`) sets ``self.prior`` and calls :meth:`set_prior`.
    """

    prior: PriorPolicy | None
    _prior_blob: bytes | None = None

    def set_prior(self, prior: PriorPolicy, blob: bytes | None = None) -> None:
        self.prior = prior
        if blob is None and prior.source and Path(prior.source).is_file():
            blob = Path(prior.source).read_bytes()
        self._prior_blob = blob

    def require_prior(self) -> PriorPolicy:
        if self.prior is None:
            raise RQError(
                f"this {getattr(self, 'rq_algo', type(self).__name__)} model has no prior attached; "
                "load it with rqcli.load_model(path), which restores the prior embedded in the zip"
            )
        return self.prior

    @property
    def prior_hash(self) -> str | None:
        return hashlib.sha256(self._prior_blob).hexdigest() if self._prior_blob else None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "prior", "_prior_blob"]

    def save(self, path, exclude=None, include=None) -> None:
        """SB3's zip, then: the prior embedded (hash-recorded) and the policy class guarded.

        The guard: the ``policy_class`` entry's pickle is replaced by one that raises an
        ImportError naming rq, so plain SB3 (``DQN.load``) refuses a customized zip instead of
        loading its residual Q-network as if it were a policy (measured before the guard: return
        35 vs 441, same action 41 % of the time). rq never unpickles it: it reads the class from
        the entry's readable metadata (:mod:`rqcli.zipdata`), which is kept as SB3 wrote it.
        """
        if isinstance(path, str | Path):
            path = Path(path)
            if path.suffix != ".zip":
                path = path.with_suffix(".zip")
        elif not (hasattr(path, "seek") and hasattr(path, "read")):
            raise RQError("a model that carries a prior saves to a path or a seekable binary file")
        super().save(path, exclude=exclude, include=include)
        extra = {}
        if self._prior_blob is not None:
            norm = self.prior.obs_norm
            meta = {
                "algo": self.prior.algo,
                "temperature": getattr(self.prior, "temperature", None),
                "std": self.prior.std,
                "sha256": self.prior_hash,
                "obs_norm": None if norm is None else norm.as_dict(),
            }
            extra = {EMBEDDED_PRIOR: self._prior_blob, EMBEDDED_PRIOR_META: json.dumps(meta)}
        _rewrite_zip(path, _guard_policy_class, extra)


def refuse_plain_load():
    """What plain SB3 runs when it unpickles a customized zip's policy class."""
    raise ImportError(
        "this zip is a model customized by rq (residual Q-learning) and needs the prior embedded "
        "in it: load it with rqcli.load_model(path) (pip install rqcli), not with SB3's .load()"
    )


class _PlainLoadGuard:
    def __reduce__(self):
        return (refuse_plain_load, ())


def _guard_policy_class(data: dict) -> dict:
    import cloudpickle

    entry = data.get("policy_class")
    if isinstance(entry, dict) and ":serialized:" in entry:
        guard = base64.b64encode(cloudpickle.dumps(_PlainLoadGuard())).decode()
        data = {**data, "policy_class": {**entry, ":serialized:": guard}}
    return data


def _rewrite_zip(path, edit_data, extra: dict) -> None:
    """Rewrite a zip (a path or a seekable file) with its ``data`` JSON edited and ``extra`` added."""
    if isinstance(path, Path):
        raw = path.read_bytes()
    else:
        path.seek(0)
        raw = path.read()
    out = io.BytesIO()
    with (
        zipfile.ZipFile(io.BytesIO(raw)) as src,
        zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst,
    ):
        for item in src.infolist():
            if item.filename in extra:
                continue
            content = src.read(item.filename)
            if item.filename == "data":
                content = json.dumps(edit_data(json.loads(content)), indent=4).encode()
            dst.writestr(item, content)
        for name, content in extra.items():
            dst.writestr(name, content)
    if isinstance(path, Path):
        path.write_bytes(out.getvalue())
    else:
        path.seek(0)
        path.truncate()
        path.write(out.getvalue())


def read_embedded_prior(path) -> tuple[bytes, dict] | None:
    """(blob, meta) of the prior stored in a customized zip, or None for a zip without one."""
    source = path if isinstance(path, str | Path) else io.BytesIO(path)
    with zipfile.ZipFile(source) as zf:
        names = zf.namelist()
        if EMBEDDED_PRIOR not in names:
            return None
        raw = zf.read(EMBEDDED_PRIOR_META) if EMBEDDED_PRIOR_META in names else b"{}"
        meta = _check_meta(raw)
        return zf.read(EMBEDDED_PRIOR), meta


def _check_meta(raw: bytes) -> dict:
    """``rq_prior.json`` as data, every field of the type :meth:`PriorCarrier.save` writes."""
    try:
        meta = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        raise RQError(f"the zip's {EMBEDDED_PRIOR_META} is not valid JSON") from None
    if not isinstance(meta, dict):
        raise RQError(f"the zip's {EMBEDDED_PRIOR_META} is not a JSON object")
    if not isinstance(meta.get("algo"), str):
        raise RQError(f"the zip's {EMBEDDED_PRIOR_META} names no prior algorithm ('algo')")
    for key in ("temperature", "std"):
        value = meta.get(key)
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if value is not None and not (number and math.isfinite(value) and value > 0):
            raise RQError(
                f"the zip's {EMBEDDED_PRIOR_META}: '{key}' must be a number > 0, got {value!r}"
            )
    if meta.get("obs_norm") is not None and not isinstance(meta["obs_norm"], dict):
        raise RQError(f"the zip's {EMBEDDED_PRIOR_META}: 'obs_norm' must be an object")
    return meta
