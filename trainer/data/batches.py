"""The training batch stream: an endless, deterministic `IterableDataset` of collated micro-batches.

Micro-batch b of a rank holds mixed-stream positions [b * B, (b + 1) * B). The dataset yields
whole batches (use `DataLoader(batch_size=None)`); DataLoader worker w produces batches
b = start + w, start + w + n, ... and the DataLoader hands them out round-robin, so the batches
arrive in order start, start + 1, ... for ANY number of workers. Resume = `start = micro-batches
already consumed`. Per-sample randomness (crop, flip, jitter, raw-depth pattern) comes from
generators keyed by (seed, source, epoch, sample key), never from global RNG state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from trainer.data.augment import color_jitter, random_geometry
from trainer.data.malloc import keep_freed_memory
from trainer.data.mixing import SourceMix
from trainer.data.order import StreamOrder
from trainer.data.raw_input import RawInput
from trainer.data.sample import Sample, key_hash

if TYPE_CHECKING:  # annotations only: the data room imports nothing of trainer.run
    from trainer.run.config import AugmentConfig

SAMPLE_SALT = 0x5341  # "SA"


@dataclass
class SourceStream:
    """One source with its per-rank stream order and raw-input spec."""

    dataset: object  # ShardDataset | HypersimDataset (len, __getitem__, stream_order)
    order: StreamOrder
    raw_input: RawInput
    name: str


def collate(examples: list[dict]) -> dict:
    """List of numpy examples -> batch: rgb uint8 (B, H, W, 3), depth / raw float32 (B, 1, H, W)."""
    return {
        "rgb": torch.from_numpy(np.stack([e["rgb"] for e in examples])),
        "depth": torch.from_numpy(np.stack([e["depth"] for e in examples])[:, None]),
        "raw": torch.from_numpy(np.stack([e["raw"] for e in examples])[:, None]),
        "key": [e["key"] for e in examples],
        "source": [e["source"] for e in examples],
    }


class TrainStream(torch.utils.data.IterableDataset):
    def __init__(self, sources: list[SourceStream], weights: list[float], crop: tuple[int, int],
                 augment: AugmentConfig | None, micro_batch: int, seed: int, start_batch: int = 0):
        super().__init__()
        self.sources = sources
        self.mix = SourceMix(weights, seed)
        self.crop = (int(crop[0]), int(crop[1]))
        self.augment = augment
        self.micro_batch = int(micro_batch)
        self.seed = int(seed)
        self.start_batch = int(start_batch)
        single_threaded_opencv()  # built in the process that forks the workers (see worker_init)

    def example(self, k: int) -> dict:
        """Mixed-stream position k -> augmented example with its raw input."""
        s, j = self.mix.locate(k)
        src = self.sources[s]
        epoch, g = src.order.locate(j)
        sample: Sample = src.dataset[g]
        rng = np.random.default_rng([self.seed, s, epoch, key_hash(sample.key), SAMPLE_SALT])
        sample = random_geometry(sample, self.crop, self.augment, rng)
        raw = src.raw_input(sample, rng)
        rgb = sample.rgb
        if self.augment is not None:
            rgb = color_jitter(rgb, self.augment.color_jitter, self.augment.hue_jitter, rng)
        return {"rgb": rgb, "depth": sample.depth, "raw": raw.astype(np.float32, copy=False),
                "key": sample.key, "source": src.name}

    def batch(self, b: int) -> dict:
        return collate([self.example(k) for k in range(b * self.micro_batch, (b + 1) * self.micro_batch)])

    def __iter__(self):
        keep_freed_memory()  # this process decodes samples (a worker, or the main one with 0 workers)
        info = torch.utils.data.get_worker_info()
        w, n = (info.id, info.num_workers) if info is not None else (0, 1)
        b = self.start_batch + w
        while True:
            yield self.batch(b)
            b += n


def worker_init(_worker_id: int) -> None:
    """Keep each DataLoader worker single-threaded (decoding is per-sample; threads just contend).
    OpenCV's thread count is set by `single_threaded_opencv` in the parent before the fork: calling
    `cv2.setNumThreads` in a forked child whose parent had started OpenCV's thread pool deadlocks."""
    torch.set_num_threads(1)
    keep_freed_memory()


def single_threaded_opencv() -> None:
    """Make OpenCV run its parallel loops inline in this process (and so in every child forked from
    it): a forked DataLoader worker inherits OpenCV's thread-pool state but not its threads, and
    its first parallel resize or its own setNumThreads call would then wait forever."""
    import cv2

    cv2.setNumThreads(1)
