"""Denoising of path-traced RGB: Intel Open Image Denoise on the CPU (PyPI `pyoidn`), or Mitsuba's OptiX
denoiser on the GPU in the CUDA variants (`make_denoiser`).

OIDN's "RT" filter takes the noisy linear HDR colour plus noise-free albedo and normal guides
(here: the G-buffer's pixel-centre first hit) and returns the denoised colour. It only works on
independent per-pixel noise, i.e. a **box** reconstruction filter; with Mitsuba's default gaussian
splatting it is nearly a no-op (docs/mitsuba.md sec. 13). Measured there at 640x480:
spp 4 -> 33.4 dB with quality "fast" (0.15 s), 34.0 dB with "high" (0.6-0.7 s).

`make_denoiser(variant)` picks: `OptixDenoiser` for a CUDA variant (Mitsuba's `mi.OptixDenoiser`, the driver's
libnvoptix; it falls back to the CPU OIDN with a warning when it cannot start), `Denoiser` otherwise. The OptiX
path has not run on a GPU here (no device): its image quality against OIDN is unmeasured.

`Denoiser` owns one OIDN device and filter and caps the device's worker threads (OIDN otherwise
starts one per core in every process, oversubscribing a machine that runs several render workers).
"""

from __future__ import annotations

import numpy as np

QUALITIES = ("fast", "balanced", "high")


def _pyoidn():
    try:
        import pyoidn
    except ImportError as exc:  # pinned in requirements.txt; a broken install should say so clearly
        raise RuntimeError(f"denoising needs the 'pyoidn' package (Intel Open Image Denoise): {exc}") from exc
    return pyoidn


class Denoiser:
    """Reusable OIDN "RT" filter on the CPU with at most `threads` worker threads (None: OIDN's
    default, one per core)."""

    camera_normals = False  # its normal guide: world space (OIDN takes either)

    def __init__(self, threads: int | None = None):
        oidn = _pyoidn()
        self._oidn = oidn
        self._device = oidn.Device(oidn.OIDN_DEVICE_TYPE_CPU)
        if threads is not None:
            self._device.set_int("numThreads", int(threads))
        self._device.commit()
        self._check("device creation")
        self._filter = oidn.Filter(self._device, oidn.OIDN_FILTER_TYPE_RT)
        self._check("filter creation")
        self._bound: tuple = ()  # OIDN reads shared numpy images: keep them alive while bound

    def _check(self, what: str) -> None:
        err = self._device.get_error()
        if err:
            raise RuntimeError(f"OIDN {what} failed: {err}")

    def __call__(self, color: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None,
                 quality: str = "fast") -> np.ndarray:
        """Denoise (H, W, 3) linear HDR colour (>= 0). `albedo` (H, W, 3) in [0, 1] and `normal`
        (H, W, 3) in [-1, 1] are noise-free guides (normal is used only together with albedo, as
        OIDN requires). Returns float32 (H, W, 3)."""
        if quality not in QUALITIES:
            raise ValueError(f"denoise quality must be one of {', '.join(QUALITIES)}, got {quality!r}")
        c = np.ascontiguousarray(np.nan_to_num(color, nan=0.0, posinf=0.0, neginf=0.0).clip(0, None), np.float32)
        if c.ndim != 3 or c.shape[2] != 3 or min(c.shape[:2]) == 0:
            raise ValueError(f"denoise: colour must be (H, W, 3), got {c.shape}")
        a = None if albedo is None else np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), np.float32)
        n = None if normal is None or a is None else np.ascontiguousarray(np.clip(normal, -1.0, 1.0), np.float32)
        for name, img in (("albedo", a), ("normal", n)):
            if img is not None and img.shape != c.shape:
                raise ValueError(f"denoise: {name} must have the colour's shape {c.shape}, got {img.shape}")
        out = np.empty_like(c)
        oidn, f = self._oidn, self._filter
        f3 = oidn.OIDN_FORMAT_FLOAT3
        for name, img in (("color", c), ("albedo", a), ("normal", n), ("output", out)):
            if img is None:
                f.unset_image(name)
            else:
                f.set_image(name, img, f3)
        f.set_bool("hdr", True)
        f.set_bool("cleanAux", a is not None)
        f.set_quality({"fast": oidn.OIDN_QUALITY_FAST, "balanced": oidn.OIDN_QUALITY_BALANCED,
                       "high": oidn.OIDN_QUALITY_HIGH}[quality])
        f.commit()
        self._check("filter commit")
        f.execute()
        self._check("filter execution")
        self._bound = (c, a, n, out)
        return out.clip(0, None)


class OptixDenoiser:
    """Mitsuba's OptiX denoiser (CUDA variants only; HDR model with albedo and normal guides), called like
    `Denoiser`. Its normal guide is in the sensor's frame: `camera_normals` tells the renderer to pass the
    G-buffer's camera-frame normals (OpenCV axes), turned here into Mitsuba's camera axes (x left, y up,
    z forward: x and y negated). `quality` is OIDN's notion and is ignored."""

    camera_normals = True

    def __init__(self):
        import mitsuba as mi

        if not mi.variant() or not mi.variant().startswith("cuda"):
            raise RuntimeError(f"the OptiX denoiser needs a CUDA variant, not {mi.variant()!r}")
        self._mi = mi
        self._by_size: dict = {}

    def __call__(self, color: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None,
                 quality: str = "fast") -> np.ndarray:
        mi = self._mi
        c = np.ascontiguousarray(np.nan_to_num(color, nan=0.0, posinf=0.0, neginf=0.0).clip(0, None), np.float32)
        h, w = c.shape[:2]
        use_n = normal is not None and albedo is not None
        key = (w, h, albedo is not None, use_n)
        if key not in self._by_size:
            self._by_size[key] = mi.OptixDenoiser(mi.ScalarVector2u(w, h), albedo=albedo is not None, normals=use_n)
        kw = {}
        if albedo is not None:
            kw["albedo"] = mi.TensorXf(np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), np.float32))
        if use_n:
            n = np.clip(normal, -1.0, 1.0).astype(np.float32) * np.array([-1.0, -1.0, 1.0], np.float32)
            kw["normals"] = mi.TensorXf(np.ascontiguousarray(n))
        out = np.array(self._by_size[key](mi.TensorXf(c), **kw), np.float32).reshape(h, w, 3)
        return out.clip(0, None)


def make_denoiser(variant: str | None, threads: int | None = None):
    """The denoiser for a Mitsuba variant: OptiX on CUDA (CPU OIDN with a warning when OptiX does not start),
    OIDN on the CPU otherwise."""
    if variant is not None and variant.startswith("cuda"):
        try:
            return OptixDenoiser()
        except Exception as e:  # noqa: BLE001 - no libnvoptix, an old driver: the CPU denoiser still works
            import warnings

            warnings.warn(f"Mitsuba's OptiX denoiser does not start ({type(e).__name__}: {e}); denoising on the CPU "
                          "with OIDN instead", RuntimeWarning, stacklevel=2)
    return Denoiser(threads=threads)


_DEFAULT: Denoiser | None = None


def denoise(color: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None,
            quality: str = "fast") -> np.ndarray:
    """Denoise with a process-wide `Denoiser` (OIDN's default thread count); see `Denoiser.__call__`."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Denoiser()
    return _DEFAULT(color, albedo, normal, quality)
