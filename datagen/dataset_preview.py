"""`datagen preview DIR --n 16 --out sheet.png`: a contact sheet of a rendered dataset.

One row per sample (the first N in index order): RGB, ground-truth depth, then each sensor's raw
depth. All depth tiles of a row share one colour range (1st-99th percentile of the valid
ground-truth and raw depths) and carry a metric scale bar; invalid pixels (0) are black.
Tiles are resized for display only (nearest neighbour, so sparse LiDAR points stay crisp).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from datagen import schema, viz


def _display_size(h: int, w: int, target_w: int = 256) -> tuple[int, int]:
    s = target_w / w
    return max(1, round(h * s)), target_w


def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if img.shape[:2] == (h, w):
        return img
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST)


def sample_row_tiles(s: dict, tile_w: int = 256) -> list[np.ndarray]:
    """Tiles for one decoded sample (`schema.decode_row`)."""
    size = _display_size(s["height"], s["width"], tile_w)
    lo, hi = viz.depth_range(s["depth"], *s["raw"].values())
    tiles = [viz.label_tile(_resize(s["rgb"], size), f"#{s['index']} rgb")]
    depth_maps = [("depth (gt)", s["depth"])] + [(name, d) for name, d in s["raw"].items()]
    for label, d in depth_maps:
        valid = float(((d > 0) & np.isfinite(d)).mean()) * 100
        tile = viz.colorize_depth(d, lo, hi)
        tile = viz.label_tile(_resize(tile, size), f"{label} {valid:.0f}%")
        tiles.append(viz.with_scale_bar(tile, lo, hi))
    return tiles


def dataset_sheet(out_dir: str | Path, n: int, out_png: str | Path, tile_w: int = 256) -> Path:
    """Write the contact sheet of the first `n` samples of `out_dir` to `out_png`; returns its path."""
    if n < 1:
        raise ValueError(f"--n must be >= 1, got {n}")
    if Path(out_png).suffix.lower() != ".png":
        raise ValueError(f"{out_png}: preview output must be a .png file")
    rows = [sample_row_tiles(schema.decode_row(r), tile_w) for r in schema.iter_dataset_rows(out_dir, limit=n)]
    if not rows:
        raise ValueError(f"{out_dir}: no samples to preview (no shards under {Path(out_dir) / 'shards'})")
    out_png = Path(out_png)
    viz.write_png(out_png, viz.grid(rows))
    return out_png
