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
