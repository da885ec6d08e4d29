"""CPU denoising of path-traced RGB with Intel Open Image Denoise (PyPI `pyoidn`).

OIDN's "RT" filter takes the noisy linear HDR colour plus noise-free albedo and normal guides
(here: the G-buffer's pixel-centre first hit) and returns the denoised colour. It only works on
independent per-pixel noise, i.e. a **box** reconstruction filter; with Mitsuba's default gaussian
splatting it is nearly a no-op (docs/mitsuba.md sec. 13). Measured there at 640x480:
spp 4 -> 33.4 dB with quality "fast" (0.15 s), 34.0 dB with "high" (0.6-0.7 s).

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


_DEFAULT: Denoiser | None = None


def denoise(color: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None,
            quality: str = "fast") -> np.ndarray:
    """Denoise with a process-wide `Denoiser` (OIDN's default thread count); see `Denoiser.__call__`."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Denoiser()
    return _DEFAULT(color, albedo, normal, quality)
