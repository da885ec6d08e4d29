"""Pictures for people: colourised depth with a metric scale bar, label maps, contact sheets.

Pure numpy + OpenCV (no renderer, no torch), so `datagen`, `trainer` and the tests can share it.
Invalid depth (0) is always drawn black.
"""

from __future__ import annotations

import cv2
import numpy as np

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def depth_range(*depths: np.ndarray, lo_pct: float = 1.0, hi_pct: float = 99.0) -> tuple[float, float]:
    """A shared colour range (metres) over the valid pixels of several depth maps."""
    vals = [d[(d > 0) & np.isfinite(d)] for d in depths if d is not None]
    vals = [v for v in vals if v.size]
    if not vals:
        return 0.0, 1.0
    allv = np.concatenate(vals)
    lo, hi = np.percentile(allv, [lo_pct, hi_pct])
    if not hi > lo:
        hi = lo + 1e-3
    return float(lo), float(hi)


def colorize_depth(depth: np.ndarray, vmin: float, vmax: float, colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8 RGB; near = warm, far = cool; invalid (<= 0) black.

    Sparse inputs are dilated by one pixel for display only so isolated points stay visible."""
    d = np.asarray(depth, dtype=np.float32)
    valid = (d > 0) & np.isfinite(d)
    t = np.clip((d - vmin) / max(vmax - vmin, 1e-9), 0.0, 1.0)
    u8 = (255 * (1.0 - t)).astype(np.uint8)
    bgr = cv2.applyColorMap(u8, colormap)
    bgr[~valid] = 0
    density = valid.mean() if valid.size else 1.0
    if 0 < density < 0.05:
        grown = cv2.dilate(bgr, np.ones((3, 3), np.uint8))
        mask = cv2.dilate(valid.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        bgr = np.where(mask[..., None], grown, 0).astype(np.uint8)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def scale_bar(width: int, vmin: float, vmax: float, height: int = 28,
              colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """A horizontal colour bar with tick labels in metres, (height, width, 3) uint8 RGB."""
    bar_h = max(height // 2, 6)
    ramp = np.linspace(vmin, vmax, max(width, 2), dtype=np.float32)[None, :].repeat(bar_h, 0)
    img = np.zeros((height, width, 3), np.uint8)
    img[:bar_h] = colorize_depth(ramp + 0.0, vmin, vmax, colormap)
    n_ticks = 5
    for i in range(n_ticks):
        x = int(round(i * (width - 1) / (n_ticks - 1)))
        val = vmin + (vmax - vmin) * i / (n_ticks - 1)
        label = f"{val:.2f} m" if vmax - vmin < 10 else f"{val:.0f} m"
        (tw, _), _ = cv2.getTextSize(label, _FONT, 0.35, 1)
        tx = min(max(x - tw // 2, 0), max(width - tw, 0))
        cv2.putText(img, label, (tx, height - 3), _FONT, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def with_scale_bar(rgb: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    return np.concatenate([rgb, scale_bar(rgb.shape[1], vmin, vmax)], axis=0)


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    """Integer label map -> RGB with a fixed hash palette; label 0 black."""
    lab = np.asarray(labels).astype(np.int64)
    h = (lab * 2654435761) & 0xFFFFFF
    rgb = np.stack([(h >> 16) & 255, (h >> 8) & 255, h & 255], axis=-1).astype(np.uint8)
    rgb[lab == 0] = 0
    return rgb


def colorize_normals(normal: np.ndarray) -> np.ndarray:
    n = np.asarray(normal, np.float32)
    valid = np.linalg.norm(n, axis=-1) > 0
    rgb = ((n * 0.5 + 0.5).clip(0, 1) * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def label_tile(img: np.ndarray, text: str) -> np.ndarray:
    out = np.ascontiguousarray(img.copy())
    cv2.rectangle(out, (0, 0), (min(out.shape[1], 8 + 7 * len(text)), 16), (0, 0, 0), -1)
    cv2.putText(out, text, (3, 12), _FONT, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def grid(rows: list[list[np.ndarray]], pad: int = 4) -> np.ndarray:
    """Stack rows of RGB tiles (each row may differ in tile count) into one sheet, black padding."""
    if not rows:
        raise ValueError("contact sheet needs at least one row")
    row_imgs = []
    for row in rows:
        h = max(t.shape[0] for t in row)
        tiles = []
        for t in row:
            t = t if t.ndim == 3 else np.repeat(t[..., None], 3, axis=-1)
            if t.shape[0] < h:
                t = np.concatenate([t, np.zeros((h - t.shape[0], t.shape[1], 3), np.uint8)], axis=0)
            tiles.append(t)
            tiles.append(np.zeros((h, pad, 3), np.uint8))
        row_imgs.append(np.concatenate(tiles[:-1], axis=1))
    w = max(r.shape[1] for r in row_imgs)
    out = []
    for r in row_imgs:
        if r.shape[1] < w:
            r = np.concatenate([r, np.zeros((r.shape[0], w - r.shape[1], 3), np.uint8)], axis=1)
        out.append(r)
        out.append(np.zeros((pad, w, 3), np.uint8))
    return np.concatenate(out[:-1], axis=0)


def write_png(path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image atomically (temporary name, then rename)."""
    from scenes.atomic import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
            raise OSError(f"{path}: could not write PNG")
