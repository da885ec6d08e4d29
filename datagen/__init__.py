"""Mitsuba 3 ground truth (`render_frame`) and the Parquet data service (`datagen render`).

Importing this package makes DRJIT_LIBLLVM_PATH known (when unset) before anything imports
drjit/mitsuba, so the LLVM backend works without user set-up.
"""

from datagen._llvm import ensure_llvm_env

ensure_llvm_env()
