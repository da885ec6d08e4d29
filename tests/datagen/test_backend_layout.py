"""The renderer backend is one subpackage: `datagen.mitsuba` is the only code that imports Mitsuba or
Dr.Jit, and importing `datagen` or its shard schema neither loads Mitsuba nor changes the environment."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
_IMPORT = re.compile(r"^\s*(import|from)\s+(mitsuba|drjit)\b", re.MULTILINE)


def _run(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO,
                          env=env)


def test_schema_import_loads_no_renderer_and_sets_nothing():
    env = {k: v for k, v in os.environ.items() if k not in ("DRJIT_LIBLLVM_PATH", "DRJIT_CACHE_DIR")}
    env["PYTHONPATH"] = str(REPO)
    code = ("import os, sys, datagen, datagen.schema; "
            "bad = [m for m in ('mitsuba', 'drjit', 'datagen.mitsuba') if m in sys.modules]; assert not bad, bad; "
            "assert 'DRJIT_LIBLLVM_PATH' not in os.environ and 'DRJIT_CACHE_DIR' not in os.environ")
    out = _run(code, env)
    assert out.returncode == 0, out.stderr


def test_backend_import_prepares_llvm_before_mitsuba():
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    env["PYTHONPATH"] = str(REPO)
    code = ("import os, sys, datagen.mitsuba as b; assert 'mitsuba' not in sys.modules; "
            "print(os.environ.get('DRJIT_LIBLLVM_PATH', '') == (b.find_libllvm() or ''))")
    out = _run(code, env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"


# bench/gpu_bench.py checks the wheels it carries to a GPU machine: which mitsuba and drjit a temporary
# prefix imports, and that the slimmed-out variants are gone. That is about the installation, not a render.
INSTALL_CHECKS = {"bench/gpu_bench.py"}


def test_only_the_backend_imports_mitsuba_or_drjit():
    offenders = []
    for pkg in ("datagen", "scenes", "sensors", "trainer", "bench"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            if (REPO / "datagen" / "mitsuba") in path.parents or str(path.relative_to(REPO)) in INSTALL_CHECKS:
                continue
            if _IMPORT.search(path.read_text()):
                offenders.append(str(path.relative_to(REPO)))
    assert not offenders, f"import mitsuba/drjit outside datagen/mitsuba/: {offenders}"


def test_kernel_cache_folder_must_be_private(tmp_path):
    """A cache folder another user could write to is refused (Dr.Jit loads machine code from it)."""
    from datagen.mitsuba import private_dir

    mine = tmp_path / "cache"
    assert private_dir(mine) and (mine.stat().st_mode & 0o777) == 0o700
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    assert not private_dir(shared)
    link = tmp_path / "link"
    link.symlink_to(mine)
    assert not private_dir(link)
