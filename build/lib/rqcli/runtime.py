"""Process-wide settings rq applies for the library and the CLI alike."""

from __future__ import annotations

import os

_CONFIGURED = False


def configure_torch() -> None:
    """One torch thread per process (``RQ_TORCH_THREADS=N`` overrides), set once.

    rq trains and evaluates small MLPs on the CPU: one thread is fastest and does not
    oversubscribe the cores when several runs share a machine (measured: the README's Python
    snippet ran 10x slower with torch's default thread count than the CLI with one thread).
    """
    global _CONFIGURED
    if _CONFIGURED:
        return
    import torch

    threads = os.environ.get("RQ_TORCH_THREADS", "1")
    try:
        n = int(threads)
    except ValueError:
        n = 1
    torch.set_num_threads(max(n, 1))
    _CONFIGURED = True


def resolve_device(device: str | None) -> str:
    """The torch device a training run uses: ``cpu`` (default), ``cuda``, ``cuda:N``, ``mps``
    or ``auto`` (cuda when torch sees one, else cpu). A device torch cannot use is refused
    here, with what torch can see, instead of failing inside SB3."""
    import torch

    from rqcli.errors import RQError

    name = (device or "cpu").strip().lower()
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return name
    if name == "mps":
        if not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
            raise RQError("--device mps: this torch build sees no MPS device; use --device cpu")
        return name
    kind, _, index = name.partition(":")
    if kind != "cuda" or (index and not index.isdigit()):
        raise RQError(f"--device must be cpu, cuda, cuda:N, mps or auto, got '{device}'")
    if not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}"
        raise RQError(
            f"--device {device}: torch ({torch.__version__}, {build}) sees no CUDA device; "
            "use --device cpu"
        )
    if index and int(index) >= torch.cuda.device_count():
        raise RQError(
            f"--device {device}: torch sees {torch.cuda.device_count()} CUDA device(s) (0-based)"
        )
    return name
