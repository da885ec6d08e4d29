"""Deterministic sample order: a seeded "shuffle buffer" that is a pure function of (seed, epoch).

A source is a list of *units* (a Parquet row group, a Hypersim frame, ...) holding consecutive
global sample numbers. Epoch e visits units in a seeded random order; consecutive units are
gathered until they hold at least `buffer` samples and the samples of that group are permuted
together. This is what a streaming shuffle buffer does (locality: one group of row groups is read
at a time) but computed from the unit sizes alone, so position p of the stream is found without
reading any data, which makes exact resume and worker/rank splitting trivial.

Rank split (DDP): each epoch's order is cut into `world` contiguous, equal slices (the remainder
is dropped, like DistributedSampler(drop_last=True)); contiguous slices keep each rank on its own
row groups. Worker split happens at the batch level (see `trainer.data.batches`).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

ORDER_SALT = 0x0D0E  # separates these generators from augmentation / sensor ones with the same seed


def epoch_order(unit_sizes: np.ndarray, seed: int, epoch: int, buffer: int, shuffle: bool = True) -> np.ndarray:
    """Global sample numbers 0..N-1 in the order epoch `epoch` visits them (int64, length N)."""
    sizes = np.asarray(unit_sizes, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]) if sizes.size else np.zeros(0, np.int64)
    if not shuffle:
        return np.arange(int(sizes.sum()), dtype=np.int64)
    rng = np.random.default_rng([int(seed), int(epoch), ORDER_SALT])
    out: list[np.ndarray] = []
    group: list[np.ndarray] = []
    held = 0
    for u in rng.permutation(sizes.size):
        if sizes[u] == 0:
            continue
        group.append(np.arange(starts[u], starts[u] + sizes[u], dtype=np.int64))
        held += int(sizes[u])
        if held >= buffer:
            out.append(rng.permutation(np.concatenate(group)))
            group, held = [], 0
    if group:
        out.append(rng.permutation(np.concatenate(group)))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


class StreamOrder:
    """Maps position j of one rank's endless stream to (epoch, global sample number).

    The rank sees `per_rank = N // world` samples per epoch; epoch e's slice is
    `epoch_order(e)[rank * per_rank : (rank + 1) * per_rank]`.
    """

    def __init__(self, unit_sizes, seed: int, buffer: int, rank: int = 0, world: int = 1, shuffle: bool = True):
        self.unit_sizes = np.asarray(unit_sizes, dtype=np.int64)
        self.total = int(self.unit_sizes.sum())
        self.seed, self.buffer, self.shuffle = int(seed), int(buffer), shuffle
        self.rank, self.world = int(rank), int(world)
        if not 0 <= self.rank < self.world:
            raise ValueError(f"rank {rank} outside world size {world}")
        self.per_rank = self.total // self.world
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()

    def __len__(self) -> int:
        return self.per_rank

    def epoch_slice(self, epoch: int) -> np.ndarray:
        if epoch not in self._cache:
            full = epoch_order(self.unit_sizes, self.seed, epoch, self.buffer, self.shuffle)
            self._cache[epoch] = full[self.rank * self.per_rank:(self.rank + 1) * self.per_rank]
            while len(self._cache) > 2:
                self._cache.popitem(last=False)
        return self._cache[epoch]

    def locate(self, j: int) -> tuple[int, int]:
        """(epoch, global sample number) at stream position j >= 0."""
        if self.per_rank == 0:
            raise IndexError("empty source (fewer samples than ranks)")
        epoch, off = divmod(int(j), self.per_rank)
        return epoch, int(self.epoch_slice(epoch)[off])
