"""Weighted source mixing as a pure function of the stream position.

Position k of the mixed stream takes its sample from source s_k, drawn from the configured weights
by a generator seeded with (seed, chunk of k); the sample is the j-th of that source's own stream,
where j counts earlier positions that drew s_k. Both s_k and j are computed from (seed, k) alone,
so a resumed run (or another rank/worker) finds the same sample for position k without replaying
the data. The paper mixes 60 K Hypersim, 10 K VKITTI2 and 15 K TartanAir images "to maintain dataset
balance"; weights here play that role for rendered shards and Hypersim-style trees.
"""

from __future__ import annotations

import numpy as np

MIX_SALT = 0x4D49  # "MI"


class SourceMix:
    def __init__(self, weights: list[float], seed: int, chunk: int = 4096):
        w = np.asarray(weights, np.float64)
        if w.ndim != 1 or w.size == 0 or not (w > 0).all():
            raise ValueError(f"source weights must be positive, got {weights}")
        self.p = w / w.sum()
        self.n = w.size
        self.seed, self.chunk = int(seed), int(chunk)
        self._counts: list[np.ndarray] = [np.zeros(self.n, np.int64)]  # draws per source before chunk c
        self._choices: dict[int, np.ndarray] = {}

    def _chunk(self, c: int) -> np.ndarray:
        ch = self._choices.get(c)
        if ch is None:
            if self.n == 1:
                ch = np.zeros(self.chunk, np.int64)
            else:
                rng = np.random.default_rng([self.seed, MIX_SALT, c])
                ch = rng.choice(self.n, size=self.chunk, p=self.p)
            if len(self._choices) > 4:
                self._choices.pop(next(iter(self._choices)))
            self._choices[c] = ch
        return ch

    def locate(self, k: int) -> tuple[int, int]:
        """(source index, position in that source's stream) of mixed position k >= 0."""
        c, off = divmod(int(k), self.chunk)
        while len(self._counts) <= c:
            i = len(self._counts) - 1
            self._counts.append(self._counts[i] + np.bincount(self._chunk(i), minlength=self.n))
        ch = self._chunk(c)
        s = int(ch[off])
        return s, int(self._counts[c][s] + np.count_nonzero(ch[:off] == s))
