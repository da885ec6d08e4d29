"""The frames a bench scores, drawn as `trainer eval` draws them: a split of a dataset opened by the evaluation
protocol, and per frame the raw input of one pattern under eval's seed (`eval_rng`). Shared by
`bench/completion.py` and `bench/grasp_curve.py`."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository before bench/


def eval_frames(data: str, split: str, val_fraction: float, pattern: str, limit: int | None = None):
    """(n, frames): the number of frames looked at (the split's, at most `limit`) and an iterator of
    (index, sample, raw (H, W) float32 metres) over those whose raw input has at least 2 points (eval skips the
    others: no alignment exists); index counts from 0 over the n frames, skipped ones included."""
    from trainer.data.raw_input import RawInput, eval_rng
    from trainer.evaluation.protocol import open_eval_data

    ds, _ = open_eval_data(data, split, val_fraction, [pattern], packages=True)
    ri = RawInput(pattern)
    n = len(ds) if limit is None else min(len(ds), limit)

    def frames():
        for g in range(n):
            s = ds[g]
            raw = np.ascontiguousarray(ri(s, eval_rng(0, s.key, pattern)), np.float32)
            if np.count_nonzero(raw > 0) >= 2:
                yield g, s, raw

    return n, frames()
