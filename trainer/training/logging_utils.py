"""Training logs: JSONL metrics, TensorBoard scalars/images and the periodic image panel.

`metrics.jsonl` holds one JSON object per record ({"step": ..., "loss": ..., ...}). On resume from
step N the records after N (written after the last checkpoint by the interrupted run) are dropped,
and TensorBoard is opened with purge_step=N+1, so the logged curve of a resumed run is exactly the
curve of an uninterrupted one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from datagen import viz
from scenes.atomic import atomic_write_text


class JsonlLog:
    def __init__(self, path: str | Path, resume_step: int | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_step is not None and self.path.exists():
            keep = [ln for ln in self.path.read_text().splitlines() if ln.strip() and _step(ln) <= resume_step]
            atomic_write_text(self.path, "".join(ln + "\n" for ln in keep))
        elif resume_step is None and self.path.exists():
            self.path.unlink()
        self._f = open(self.path, "a")

    def write(self, record: dict) -> None:
        self._f.write(json.dumps(_jsonable(record)) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _step(line: str) -> int:
    try:
        return int(json.loads(line).get("step", -1))
    except ValueError:
        return 1 << 62  # a torn last line from a killed run: drop it


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if hasattr(v, "item"):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def read_jsonl(path: str | Path) -> list[dict]:
    return [json.loads(ln) for ln in Path(path).read_text().splitlines() if ln.strip()]


class TensorBoard:
    """Thin wrapper that is a no-op when disabled (or on non-zero ranks)."""

    def __init__(self, log_dir: str | Path | None, purge_step: int | None = None):
        self.w = None
        if log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.w = SummaryWriter(str(log_dir), purge_step=purge_step)

    def scalars(self, step: int, values: dict, prefix: str = "train/") -> None:
        if self.w is None:
            return
        for k, v in values.items():
            if isinstance(v, int | float) and math.isfinite(float(v)):
                self.w.add_scalar(prefix + k, float(v), step)

    def image(self, tag: str, step: int, rgb: np.ndarray) -> None:
        if self.w is not None:
            self.w.add_image(tag, rgb, step, dataformats="HWC")

    def close(self) -> None:
        if self.w is not None:
            self.w.flush()
            self.w.close()


MIN_TILE_WIDTH = 240  # pixels


def image_panel(rgb: np.ndarray, raw: np.ndarray, pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """One row of tiles: RGB | raw input | prediction | ground truth (shared metric colour range and
    scale bar) | absolute relative error |pred - gt| / gt on valid pixels (0 to 20 %, black = no GT)."""
    k = max(1, -(-MIN_TILE_WIDTH // rgb.shape[1]))  # small training crops: enlarge so labels stay legible
    if k > 1:
        rgb, raw, pred, gt = (np.repeat(np.repeat(a, k, axis=0), k, axis=1) for a in (rgb, raw, pred, gt))
    lo, hi = viz.depth_range(gt, pred)
    tiles = [viz.label_tile(np.ascontiguousarray(rgb), "rgb")]
    for name, d in (("input", raw), ("pred", pred), ("gt", gt)):
        tiles.append(viz.with_scale_bar(viz.label_tile(viz.colorize_depth(d, lo, hi), name), lo, hi))
    valid = gt > 0
    rel = np.zeros_like(gt, dtype=np.float32)
    rel[valid] = np.abs(pred[valid] - gt[valid]) / gt[valid]
    # colorize_depth maps small -> warm; invert so large errors are warm. Invalid -> black.
    err = np.where(valid, 0.2 - np.clip(rel, 0, 0.2) + 1e-6, 0.0).astype(np.float32)
    tiles.append(viz.label_tile(viz.colorize_depth(err, 0.0, 0.2), "abs rel err 0-20%"))
    return viz.grid([tiles])
