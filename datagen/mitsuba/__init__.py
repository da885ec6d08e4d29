"""The Mitsuba 3 backend: the only package of the project that imports `mitsuba` or `drjit`.

    pool.py       StructureKey / ScenePool: which compiled Mitsuba scene a `scenes.Scene` is written into
    loaded.py     LoadedScene: one loaded Mitsuba scene of fixed structure, edited in place per Scene
    renderer.py   Renderer / render_frame: Scene -> scenes.frame.Frame (path-traced RGB + exact G-buffer)
    emitters.py   the pooled emitters: Mitsuba dicts, writing a scenes.Light, parking
    merged.py     the merged mesh: every shape as one Mitsuba mesh with per-face ids and materials
    atlas.py      the merged mesh's base colours: one texel atlas as a Python Mitsuba texture
    bsdf.py       the merged mesh's BSDF: principled's diffuse + GGX lobes as a Python Mitsuba plugin
    raycaster.py  intersect / MitsubaRayCaster: ray queries against a LoadedScene (scenes.frame.RayCaster)
    surface.py    numpy normals, texture coordinates and albedo of hits, from what LoadedScene wrote
    denoise.py    Denoiser: OIDN on the CPU; OptixDenoiser (Mitsuba's OptiX) in the CUDA variant

Importing this package prepares the process for Dr.Jit's LLVM backend before anything imports
drjit: DRJIT_LIBLLVM_PATH (libLLVM >= 16; 14/15 crash with drjit 1.5, 19 works) when unset, and a
kernel cache folder when HOME is unset. `select_variant` picks llvm_ad_rgb, falling back to
scalar_rgb with a warning. Everything numpy-only (meshing, texture baking, camera geometry,
validation) lives in `scenes/`.
"""

from __future__ import annotations

import glob
import os
import tempfile
import warnings
from pathlib import Path

SUPPORTED_VARIANTS = ("llvm_ad_rgb", "scalar_rgb", "cuda_ad_rgb")

_CANDIDATES = (
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
    "/usr/lib/aarch64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/aarch64-linux-gnu/libLLVM-19.so",
    "/usr/lib/llvm-19/lib/libLLVM.so.19.1",
    "/usr/lib/llvm-19/lib/libLLVM-19.so",
)


def find_libllvm() -> str | None:
    """Path of a shared libLLVM >= 16 on this machine, or None."""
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


def private_dir(path: Path) -> bool:
    """True when `path` is (or was just made) a folder owned by this user that no one else can write:
    Dr.Jit loads compiled machine code from its kernel cache, so a cache another user can write to
    would run their code in this process."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.lstat()
    except OSError:
        return False
    import stat

    return (stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022
            and os.access(path, os.W_OK))


def ensure_drjit_cache() -> None:
    """Dr.Jit caches compiled kernels under $HOME/.drjit; with HOME unset the disk cache is off and
    every process recompiles (0.5-0.7 s per kernel set), so point DRJIT_CACHE_DIR at a project-local
    folder (ignored by git), else a per-user one in the temporary folder, in that case; each only
    when `private_dir` holds (no cache at all beats one another user can write)."""
    if os.environ.get("HOME") or os.environ.get("DRJIT_CACHE_DIR"):
        return
    for base in (Path(__file__).resolve().parents[2] / ".drjit",
                 Path(tempfile.gettempdir()) / f"any2full-drjit-{os.getuid()}"):
        if private_dir(base):
            os.environ["DRJIT_CACHE_DIR"] = str(base)
            return


ensure_llvm_env()
ensure_drjit_cache()


def _llvm_works() -> str | None:
    """None if the LLVM backend initializes, else the reason it does not."""
    try:
        import drjit as dr
        import mitsuba as mi
        import numpy as np

        mi.set_variant("llvm_ad_rgb")
        x = mi.Float([1.0, 2.0])
        dr.eval(x)
        if not np.allclose(np.array(x), [1.0, 2.0]):
            return "LLVM backend returned wrong values"
    except Exception as exc:  # drjit raises RuntimeError/ImportError variants depending on what failed
        return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return None


def select_variant(variant: str | None) -> str:
    """The Mitsuba variant to use (and now set): `variant` if given (validated), else llvm_ad_rgb,
    falling back to scalar_rgb with a warning when the LLVM backend (libLLVM >= 16 via
    DRJIT_LIBLLVM_PATH) is missing."""
    import mitsuba as mi

    if variant is not None:
        if variant not in SUPPORTED_VARIANTS:
            raise ValueError(f"Renderer variant must be one of {', '.join(SUPPORTED_VARIANTS)}, got {variant!r}")
        if variant not in mi.variants():
            raise ValueError(f"Mitsuba variant {variant!r} is not in this Mitsuba build ({', '.join(mi.variants())})")
        if variant == "llvm_ad_rgb":
            why = _llvm_works()
            if why:
                raise RuntimeError(f"Mitsuba variant llvm_ad_rgb does not work here: {why}. Install libLLVM >= 16 "
                                   f"(Debian: libllvm19) or set DRJIT_LIBLLVM_PATH")
        mi.set_variant(variant)
        return variant
    why = _llvm_works()
    if why is None:
        return "llvm_ad_rgb"
    warnings.warn(f"Mitsuba's LLVM backend is unavailable ({why}); falling back to scalar_rgb, which renders "
                  f"~3x slower and builds the G-buffer with a per-ray Python loop. Install libLLVM >= 16 (Debian: "
                  f"libllvm19) or set DRJIT_LIBLLVM_PATH.", RuntimeWarning, stacklevel=3)
    mi.set_variant("scalar_rgb")
    return "scalar_rgb"


def cuda_variant_problem(variant: str = "cuda_ad_rgb") -> str | None:
    """None when Mitsuba's CUDA `variant` starts and evaluates a kernel, else why not (one line). Sets the
    variant in this process; without a usable GPU `mi.set_variant('cuda_ad_rgb')` raises ImportError."""
    from datagen.errors import one_line

    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as e:
        return f"Mitsuba is not installed ({one_line(e)})"
    if variant not in mi.variants():
        return f"this Mitsuba build has no {variant} variant"
    try:
        mi.set_variant(variant)
        dr.eval(mi.Float([1.0, 2.0]))
    except ImportError as e:
        return f"Mitsuba's {variant} does not start ({one_line(e)})"
    except Exception as e:  # noqa: BLE001 - Dr.Jit raises RuntimeError and others for a broken CUDA set-up
        return f"Mitsuba's {variant} does not start ({type(e).__name__}: {one_line(e)})"
    return None


def set_thread_count(n: int) -> None:
    """Dr.Jit worker threads for this process (LLVM kernels and scalar rendering alike)."""
    import drjit as dr

    dr.set_thread_count(int(n))
