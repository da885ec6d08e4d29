"""`Deadline`: how long one sample may take before its worker is killed and the sample retried.

A plain value of the run contract (`datagen.engine`), here on its own so the worker pool and both
engines take it without importing the contract module.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass


@dataclass(frozen=True)
class Deadline:
    """Wall-clock seconds a sample may take from its start (on a worker) to its finished row.

    fixed: the deadline when given (`--sample-timeout`), else it follows the measured sample times:
    `first` until `warmup` samples have finished (the first ones include Mitsuba's kernel compile and
    the scene pool's build), then max(floor, factor x median of the last `window` sample times). At
    640x480 a sample takes ~1-4 s on 2 cores, so the floor dominates: only a sample that is stuck (a
    deadlock, a livelock in a driver, a swapped-out machine) reaches it. A worker's start-up and its
    first sample (imports, renderer set-up, kernel compile on a cold cache) get at least `startup`.
    """

    fixed: float | None = None
    first: float = 900.0
    startup: float = 300.0
    floor: float = 300.0
    factor: float = 20.0
    warmup: int = 3
    window: int = 64

    def __post_init__(self):
        if self.fixed is not None and not self.fixed > 0:
            raise ValueError(f"sample deadline must be > 0 seconds, got {self.fixed}")

    def seconds(self, observed: list[float]) -> float:
        if self.fixed is not None:
            return float(self.fixed)
        if len(observed) < self.warmup:
            return self.first
        return max(self.floor, self.factor * statistics.median(observed[-self.window:]))
