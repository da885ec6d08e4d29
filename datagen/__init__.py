"""Mitsuba 3 ground truth (`render_frame`) and the Parquet data service (`datagen render`).

Importing this package makes DRJIT_LIBLLVM_PATH known (when unset) before anything imports
drjit/mitsuba, so the LLVM backend works without user set-up. `render_frame` is exported lazily so
that `import datagen` does not import Mitsuba.
"""

from datagen._llvm import ensure_llvm_env

ensure_llvm_env()


def _ensure_drjit_cache() -> None:
    """Dr.Jit caches compiled kernels under $HOME/.drjit; with HOME unset the disk cache is off and
    every process recompiles (0.5-0.7 s per kernel set, shared/reference/mitsuba.md sec. 10.2), so
    point DRJIT_CACHE_DIR at a project-local folder (ignored by git) in that case."""
    import os
    import tempfile
    from pathlib import Path

    if os.environ.get("HOME") or os.environ.get("DRJIT_CACHE_DIR"):
        return
    for base in (Path(__file__).resolve().parent.parent / ".drjit", Path(tempfile.gettempdir()) / "any2full-drjit"):
        try:
            base.mkdir(parents=True, exist_ok=True)
            if os.access(base, os.W_OK):
                os.environ["DRJIT_CACHE_DIR"] = str(base)
                return
        except OSError:
            continue


_ensure_drjit_cache()


def __getattr__(name: str):
    if name == "render_frame":
        from datagen.render import render_frame

        return render_frame
    raise AttributeError(f"module 'datagen' has no attribute {name!r}")
