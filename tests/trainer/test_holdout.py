"""`trainer eval --holdout`: captures without ground truth are scored on a seeded fraction of their own
raw returns, hidden in blocks; other patterns are refused, and without --holdout the error says to use it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import reader_fixtures as fx
import torch

from trainer.cli import main
from trainer.data.readers import open_reader
from trainer.data.readers.base import NATIVE
from trainer.evaluation.holdout import HoldoutDataset, block_size, hidden_mask
from trainer.model.any2full import Any2Full

SIZE = "42"


def test_hidden_mask_takes_whole_blocks_of_valid_pixels_only():
    rng = np.random.default_rng(0)
    valid = rng.random((96, 128)) < 0.4
    m1 = hidden_mask(valid, 0.2, np.random.default_rng(7), 12)
    m2 = hidden_mask(valid, 0.2, np.random.default_rng(7), 12)
    assert np.array_equal(m1, m2) and not (m1 & ~valid).any()
    frac = m1.sum() / valid.sum()
    assert 0.2 <= frac < 0.2 + 12 * 12 / valid.sum()  # at least the fraction, overshooting by < one block
    # hidden pixels come in whole blocks of the grid shifted by the generator's first draw: in every
    # block of that grid the valid pixels are all hidden or none is
    oy, ox = (int(v) for v in np.random.default_rng(7).integers(0, 12, size=2))
    assert (oy, ox) != (0, 0)  # the case the unshifted check missed
    assert whole_blocks(m1, valid, 12, oy, ox)
    # ...and of no other grid: a check on the wrong one (the unshifted grid included) fails
    assert not any(whole_blocks(m1, valid, 12, y, x) for y in range(12) for x in range(12) if (y, x) != (oy, ox))
    other = hidden_mask(valid, 0.2, np.random.default_rng(8), 12)
    oy8, ox8 = (int(v) for v in np.random.default_rng(8).integers(0, 12, size=2))
    assert (oy8, ox8) != (oy, ox) and whole_blocks(other, valid, 12, oy8, ox8)  # the offset is drawn per frame
    assert block_size(640) == 26 and block_size(64) == 8


def whole_blocks(hidden: np.ndarray, valid: np.ndarray, block: int, oy: int, ox: int) -> bool:
    """Every block of the grid shifted by (oy, ox) (pixel (y, x) in block ((y + oy) // block, (x + ox) // block))
    has its valid pixels all hidden or none hidden."""
    h, w = valid.shape
    tile = ((np.arange(h)[:, None] + oy) // block) * w + (np.arange(w)[None, :] + ox) // block
    n_valid = np.bincount(tile[valid], minlength=tile.max() + 1)
    n_hidden = np.bincount(tile[hidden], minlength=tile.max() + 1)
    return bool(np.all((n_hidden == 0) | (n_hidden == n_valid)))


def test_holdout_dataset_moves_hidden_returns_into_the_ground_truth(tmp_path):
    cap = fx.write_capture(tmp_path / "cap", n=2, gt=False)["path"]
    ds = open_reader("folder", cap)
    assert not ds.has_gt
    ho = HoldoutDataset(ds, 0.2, seed=3)
    for i in range(len(ds)):
        raw, s = ds[i].raw[NATIVE], ho[i]
        hidden, kept = s.depth > 0, s.raw[NATIVE] > 0
        assert not (hidden & kept).any() and np.array_equal(hidden | kept, raw > 0)
        assert np.array_equal(s.depth[hidden], raw[hidden]) and hidden.sum() >= 0.2 * (raw > 0).sum()
        assert np.array_equal(ho[i].depth, s.depth)  # seeded: the same pixels every time
    with pytest.raises(ValueError, match="fraction"):
        HoldoutDataset(ds, 1.5)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    p = tmp_path_factory.mktemp("ckpt") / "Any2Full_vitt.pth"
    torch.save(Any2Full("vitt", input_size=int(SIZE)).state_dict(), p)
    return p


def test_eval_holdout_on_captures_without_gt(weights, tmp_path, capsys, monkeypatch):
    cap = fx.write_capture(tmp_path / "cap", n=3)["path"]
    inputs = []  # the raw depth each forward completed from (one pattern: one frame a call)
    forward = Any2Full.forward

    def spy(self, rgb, depth, *a, **k):
        inputs.append(depth[0, 0].cpu().numpy().copy())
        return forward(self, rgb, depth, *a, **k)
    shutil.rmtree(cap / "gt")
    argv = ["eval", "--checkpoint", str(weights), "--input-size", SIZE, "--data", f"folder:{cap}"]
    assert main(argv) == 2
    assert "--holdout" in capsys.readouterr().err  # the error says what to do
    assert main(argv + ["--holdout", "0.2", "--patterns", "holes"]) == 2
    assert "only the native input" in capsys.readouterr().err
    monkeypatch.setattr(Any2Full, "forward", spy)
    assert main(argv + ["--holdout", "0.2", "--out", str(tmp_path / "e")]) == 0
    r = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert r["patterns"] == ["native"] and r["results"]["native"]["n"] == 3
    assert "20 % of each frame's raw returns hidden in 8 px blocks" in r["protocol"]
    for meth in ("model", "baseline"):
        assert 0 < r["results"]["native"][meth]["absrel"] < 10
    # what the model completed from: each frame's kept returns, never one of the hidden (scored) pixels
    frames = open_reader("folder", cap)
    held = HoldoutDataset(frames, 0.2, seed=0)
    assert len(inputs) == 3
    for i, seen in enumerate(inputs):
        raw, s = frames[i].raw[NATIVE], held[i]
        assert np.array_equal(seen, s.raw[NATIVE])
        assert not ((seen > 0) & (s.depth > 0)).any() and (s.depth > 0).sum() >= 0.2 * (raw > 0).sum()
        assert np.array_equal((seen > 0) | (s.depth > 0), raw > 0)
    md = (tmp_path / "e" / "eval.md").read_text()
    assert md.startswith("Protocol: holdout") and "never scored" in md
