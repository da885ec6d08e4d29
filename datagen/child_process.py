"""What every process a render spawns does first: die with its parent (a leaf module: the worker
pool and the render process both import it)."""

from __future__ import annotations

import os
import signal


def die_with_parent(parent_pid: int) -> None:
    """Linux: ask the kernel to SIGKILL this process when its parent dies (a SIGKILLed `datagen render`
    must not leave orphan renderers behind); elsewhere the task loop polls the parent pid."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # parent died before prctl took effect
        os._exit(1)
