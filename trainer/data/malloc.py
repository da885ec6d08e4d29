"""Allocator tuning for the process that decodes and augments samples: keep freed buffers for reuse.

Every sample allocates a few MB of full-frame arrays (decoded RGB, resized depth and labels,
sensor masks, the raw map). With glibc's defaults, blocks above the dynamic mmap threshold are
mmap'd and unmapped again on free, and free space at the top of the heap is trimmed back to the
kernel, so each sample touches fresh pages that the kernel must fault in and zero: measured ~1900
page faults and ~3 ms of kernel time per 640x480 sample with the paper recipe (bench/train.py),
a quarter of the per-sample budget. Raising M_MMAP_THRESHOLD to glibc's maximum (32 MiB on 64-bit)
and M_TRIM_THRESHOLD to 1 GiB keeps those blocks on the heap for the next sample. Cost: the
process keeps its per-sample high-water mark (tens of MB) instead of returning it; blocks above
32 MiB are still mapped and unmapped. Parquet row groups live in pyarrow's own pool (mimalloc)
and are unaffected. Constants from glibc's <malloc.h>; other C libraries are left alone.
"""

from __future__ import annotations

import ctypes
import platform

M_TRIM_THRESHOLD = -1  # glibc <malloc.h>
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_MAX = 32 << 20  # glibc's DEFAULT_MMAP_THRESHOLD_MAX on 64-bit
TRIM_THRESHOLD = 1 << 30

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Apply the tuning once per process; True when it is in effect (glibc), False elsewhere."""
    global _applied
    if _applied is None:
        _applied = False
        if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
            try:
                libc = ctypes.CDLL(None)
                _applied = bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX)) and bool(
                    libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
            except (OSError, AttributeError):  # no mallopt symbol: leave the allocator as it is
                _applied = False
    return _applied
