"""issue 33 item 8: the schema-4 shard loader's maps are read-only zero-copy views of the Arrow buffers;
scoring (`trainer eval`, fit's validation) and the export's gap make tensors from them without PyTorch's
"The given NumPy array is not writable" UserWarning, copying only the read-only ones."""

from __future__ import annotations

import warnings

import numpy as np
import torch

from trainer.data.sample import Sample
from trainer.model.any2full import Any2Full


def read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


class Views:
    """Two samples shaped as ShardDataset gives them: depth and a raw column read-only (Arrow views)."""

    def __len__(self):
        return 2

    def __getitem__(self, i):
        rng = np.random.default_rng(i)
        depth = rng.uniform(1.0, 3.0, (42, 56)).astype(np.float32)
        raw = np.where(rng.random((42, 56)) < 0.2, depth, 0).astype(np.float32)
        rgb = rng.integers(0, 255, (42, 56, 3), dtype=np.uint8)
        return Sample(key=f"s{i}", rgb=rgb, depth=read_only(depth), K=np.eye(3), raw={"raw_tof": read_only(raw)})


def test_scoring_and_the_export_gap_do_not_warn_on_read_only_views():
    from trainer.export.official import measure_gap
    from trainer.scoring.score import evaluate

    torch.manual_seed(0)
    model = Any2Full("vitt", input_size=42)
    ds = Views()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the torch UserWarning fails the test
        res = evaluate(model, [ds], ["column:raw_tof", "random(50)"], torch.device("cpu"), baseline=False)
        gap = measure_gap(model, model, ds, "column:raw_tof", 2)
    assert res["n_samples"] == 2 and gap["n"] == 2
    from trainer.scoring.score import sample_batch

    s = ds[0]
    b = sample_batch(s, [s.raw["raw_tof"], s.raw["raw_tof"]])
    assert b["depth"].shape == (2, 1, 42, 56) and b["raw"].shape == (2, 1, 42, 56) and b["rgb"].shape == (2, 42, 56, 3)
    assert not np.shares_memory(b["depth"].numpy(), s.depth)  # the read-only view: copied once
    assert not np.shares_memory(b["raw"].numpy(), s.raw["raw_tof"])  # stacked: copied
    assert np.shares_memory(b["rgb"].numpy(), s.rgb)  # the decoded, writable rgb: shared, no copy
    np.testing.assert_array_equal(b["depth"][1, 0].numpy(), s.depth)
