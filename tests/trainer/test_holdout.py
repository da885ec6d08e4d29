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
    # hidden pixels come in blocks: a hidden pixel's block neighbours that are valid are hidden too
    ys, xs = np.nonzero(m1)
    assert len({(y // 12, x // 12) for y, x in zip(ys, xs, strict=True)}) < m1.sum() / 4
    assert block_size(640) == 26 and block_size(64) == 8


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


def test_eval_holdout_on_captures_without_gt(weights, tmp_path, capsys):
    cap = fx.write_capture(tmp_path / "cap", n=3)["path"]
    shutil.rmtree(cap / "gt")
    argv = ["eval", "--checkpoint", str(weights), "--input-size", SIZE, "--data", f"folder:{cap}"]
    assert main(argv) == 2
    assert "--holdout" in capsys.readouterr().err  # the error says what to do
    assert main(argv + ["--holdout", "0.2", "--patterns", "holes"]) == 2
    assert "only the native input" in capsys.readouterr().err
    assert main(argv + ["--holdout", "0.2", "--out", str(tmp_path / "e")]) == 0
    r = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert r["patterns"] == ["native"] and r["results"]["native"]["n"] == 3
    assert "20 % of each frame's raw returns hidden in 8 px blocks" in r["protocol"]
    for meth in ("model", "baseline"):
        assert 0 < r["results"]["native"][meth]["absrel"] < 10
    md = (tmp_path / "e" / "eval.md").read_text()
    assert md.startswith("Protocol: holdout") and "never scored" in md
