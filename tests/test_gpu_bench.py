"""bench/gpu.sh and scripts/fetch_gpu_wheels.py (issue 34 sec. 3) without a GPU: the slimmed mitsuba wheel
is a valid wheel without the ten spectral / polarized / mono variants, the script prints one line and exits 0
where no GPU is, and its dry run installs the slimmed cp311 set into a temporary prefix, from which
`llvm_ad_rgb` renders (a Cornell box in the check, a `datagen render` frame in the scene step)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def fetch_module():
    spec = importlib.util.spec_from_file_location("fetch_gpu_wheels", REPO / "scripts" / "fetch_gpu_wheels.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_slimming_drops_the_ten_variants_and_keeps_a_valid_record(tmp_path):
    fw = fetch_module()
    members = {f"mitsuba/{b}_{k}.cpython-312-x86_64-linux-gnu.so": b"x" * 10
               for b in ("scalar", "llvm_ad", "cuda_ad")
               for k in ("rgb", "mono", "mono_polarized", "spectral", "spectral_polarized")
               if not (b == "scalar" and k.startswith("mono"))}  # 3.9.1 ships no scalar mono variants
    members.update({"mitsuba/data/srgb.coeff": b"c" * 100, "mitsuba/plugins/path.so": b"p",
                    "mitsuba/__init__.py": b"", "mitsuba-3.9.1.dist-info/METADATA": b"Name: mitsuba\n"})
    src = tmp_path / "mitsuba-3.9.1-cp312-cp312-manylinux_2_28_x86_64.whl"
    rec = "".join(f"{n},{fw._record_hash(d)},{len(d)}\n" for n, d in members.items())
    with zipfile.ZipFile(src, "w") as z:
        for n, d in members.items():
            z.writestr(n, d)
        z.writestr("mitsuba-3.9.1.dist-info/RECORD", rec + "mitsuba-3.9.1.dist-info/RECORD,,\n")
    fw.check_wheel(src)
    dst = tmp_path / "out" / src.name
    dst.parent.mkdir()
    gone = fw.slim_mitsuba(src, dst)
    assert len(gone) == 11 and "mitsuba/data/srgb.coeff" in gone
    fw.check_wheel(dst)  # RECORD lists exactly the members left, hashes intact
    names = set(zipfile.ZipFile(dst).namelist())
    kept = {n.split("/")[1].split(".")[0] for n in names if n.endswith(".so") and "plugins" not in n}
    assert kept == {"scalar_rgb", "llvm_ad_rgb", "cuda_ad_rgb"} and "mitsuba/plugins/path.so" in names


def test_without_a_gpu_one_line_and_exit_0(tmp_path):
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "nvidia-smi").write_text("#!/bin/sh\nexit 9\n")  # present but finding no GPU, as on a CPU node
    (fake / "nvidia-smi").chmod(0o755)
    env = dict(os.environ, PATH=f"{fake}{os.pathsep}{os.environ['PATH']}")
    r = subprocess.run(["bash", str(REPO / "bench" / "gpu.sh")], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("\n") == 1 and "needs a CUDA GPU" in r.stdout and not r.stderr


@pytest.mark.slow
def test_dry_run_installs_the_slimmed_cp311_set_and_renders_from_it(tmp_path):
    """The device's install path on this machine's wheels: fetch (cached under ~/.cache/any2full), slim,
    pip install --target a temporary prefix, check the variant and render one scene frame with
    `python -m datagen render` importing mitsuba and drjit from that prefix."""
    env = dict(os.environ, GPU_BENCH_ONLY="install,check,scenes", GPU_BENCH_SCENE_N="1",
               GPU_BENCH_WORK=str(tmp_path / "work"), GPU_BENCH_REF=str(tmp_path / "no_ref"),
               PYTHON=sys.executable)
    r = subprocess.run(["bash", str(REPO / "bench" / "gpu.sh"), "--dry-run"], capture_output=True, text=True,
                       env=env, timeout=600, cwd=REPO)
    if r.returncode != 0 and "pip could not download" in r.stdout + r.stderr:
        pytest.skip(f"pip cannot download the wheels here and none are cached: {r.stdout.strip()[-300:]}")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    out = r.stdout
    site = str(tmp_path / "work" / "site")
    assert f"mitsuba 3.9.1 from {site}/mitsuba" in out, out
    assert "llvm_ad_rgb: cornell box 256x256 spp 4" in out and "slimmed variants absent: True" in out
    assert "MISSING" not in out and "  missing: " not in out, out
    row = next(ln for ln in out.splitlines() if ln.startswith("| scene warehouse_black"))
    assert "FAILED" not in row and "frames/s" in row and "no CPU reference" in row, row
    installed = {p.name.split("-")[0] for p in (tmp_path / "work" / "site").glob("*.dist-info")}
    assert installed == {"mitsuba", "drjit", "trimesh", "openexr", "qoi"}
    assert not list((tmp_path / "work" / "site" / "mitsuba").glob("*spectral*.so"))
