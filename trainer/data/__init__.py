"""Training data: shard and Hypersim sources, deterministic ordering, mixing, augmentation, raw inputs.

Every sample the trainer sees is a pure function of (seed, rank, micro-batch position): the order
of each source is a seeded permutation per epoch (`order.py`), sources are interleaved by a seeded
weighted draw (`mixing.py`), and augmentation and raw-depth sampling draw from generators keyed by
(seed, source, sample key, epoch). Resuming a run is therefore "start at position p".
"""

from trainer.data.errors import DataError

__all__ = ["DataError"]
