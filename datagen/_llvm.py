"""Locate a shared libLLVM for Dr.Jit's LLVM backend before drjit/mitsuba are imported.

Dr.Jit loads libLLVM at run time from DRJIT_LIBLLVM_PATH; libLLVM 14/15 crash with drjit 1.5,
19 works (shared/reference/mitsuba.md sec. 2). We set the variable only when the user has not.
"""

from __future__ import annotations

import glob
import os

_CANDIDATES = (
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
    "/usr/lib/aarch64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/aarch64-linux-gnu/libLLVM-19.so",
    "/usr/lib/llvm-19/lib/libLLVM.so.19.1",
    "/usr/lib/llvm-19/lib/libLLVM-19.so",
)


def find_libllvm() -> str | None:
    for path in _CANDIDATES:
        if os.path.exists(path):
            return path
    patterns = ("/usr/lib/*/libLLVM*.so.1[6-9]*", "/usr/lib/*/libLLVM-1[6-9].so", "/usr/lib/*/libLLVM.so.2*")
    for pattern in patterns:
        hits = sorted(glob.glob(pattern))
        if hits:
            return hits[-1]
    return None


def ensure_llvm_env() -> str | None:
    """Set DRJIT_LIBLLVM_PATH when unset; return the path in use (None if none was found)."""
    current = os.environ.get("DRJIT_LIBLLVM_PATH")
    if current:
        return current
    path = find_libllvm()
    if path:
        os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path
