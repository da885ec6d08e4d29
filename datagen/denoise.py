"""CPU denoising of path-traced RGB with Intel Open Image Denoise (PyPI `pyoidn`).

OIDN's "RT" filter takes the noisy linear HDR colour plus noise-free albedo and normal guides
(here: the G-buffer's pixel-centre first hit) and returns the denoised colour. It only works on
independent per-pixel noise, i.e. a **box** reconstruction filter; with Mitsuba's default gaussian
splatting it is nearly a no-op (shared/reference/mitsuba.md sec. 13). Measured there at 640x480:
spp 4 -> 33.4 dB with quality "fast" (0.15 s), 34.0 dB with "high" (0.6-0.7 s).
"""

from __future__ import annotations

import numpy as np

QUALITIES = ("fast", "balanced", "high")


def denoise(color: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None,
            quality: str = "fast") -> np.ndarray:
    """Denoise (H, W, 3) linear HDR colour (>= 0). `albedo` (H, W, 3) in [0, 1] and `normal`
    (H, W, 3) in [-1, 1] are optional noise-free guides (pass both or neither for best results).
    Returns float32 (H, W, 3)."""
    if quality not in QUALITIES:
        raise ValueError(f"denoise quality must be one of {', '.join(QUALITIES)}, got {quality!r}")
    try:
        import pyoidn
    except ImportError as exc:  # pinned in requirements.txt; a broken install should say so clearly
        raise RuntimeError(f"denoising needs the 'pyoidn' package (Intel Open Image Denoise): {exc}") from exc
    c = np.ascontiguousarray(np.nan_to_num(color, nan=0.0, posinf=0.0, neginf=0.0).clip(0, None), np.float32)
    if c.ndim != 3 or c.shape[2] != 3:
        raise ValueError(f"denoise: colour must be (H, W, 3), got {c.shape}")
    a = None if albedo is None else np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), np.float32)
    n = None if normal is None else np.ascontiguousarray(np.clip(normal, -1.0, 1.0), np.float32)
    if a is None or n is None:  # OIDN needs albedo whenever normal is given
        n = None
    out = pyoidn.denoise(c, a, n, hdr=True, clean_aux=a is not None, quality=quality)
    return np.asarray(out, np.float32).clip(0, None)
