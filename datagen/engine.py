"""The run contract that both engines (local pool, Ray) implement.

`datagen.service` plans a run and hands an engine (picked by name in `datagen.engines`) a `RunJob`
(everything that decides the bytes of the shards, plus the worker settings) and the shard ids to do;
the engine renders them and reports through `RunEvents`. Both engines use the same three steps per
shard, defined here once:

1. `claim_shard`: take the shard's lock (non-blocking; a busy shard belongs to another run and is
   skipped), re-read the manifest (a shard that another run finished meanwhile is kept), remove
   temporaries of killed writers and forget a stale entry. Locks are held only for shards in flight.
2. render the samples [start, stop) in index order into a `ShardWriter`, with the per-sample
   `Deadline` (a sample past it is killed and retried; after `max_attempts` the run stops with a
   `SampleError` naming the index and the seeds);
3. `publish_shard`: seal the temporary file (fsync, SHA-256), then, under the manifest lock, check
   that the manifest still describes this run's dataset, rename the file into place and record it.
   A shard of a dataset that was replaced meanwhile (`--overwrite` by another run) is discarded
   and the run stops with `StaleRunError`: the manifest never vouches for a mix of two datasets.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass, field
from pathlib import Path

from datagen import manifest
from datagen.deadline import Deadline
from datagen.errors import StaleRunError
from datagen.sample import SampleSpec
from datagen.writer import ShardInfo, ShardLock, ShardWriter, remove_temporaries, sha256_file, shard_name

SHARDS_DIR = "shards"


@dataclass(frozen=True)
class RunJob:
    """What an engine needs to render shards of one dataset (picklable: Ray ships it to its tasks)."""

    spec: SampleSpec
    out: Path
    dataset: dict  # the manifest's identity of this dataset; checked at every claim and publish
    n: int
    shard_size: int
    row_group_size: int
    workers: int
    threads: int
    deadline: Deadline = field(default_factory=Deadline)
    max_attempts: int = 2  # first try + one retry, for errors, crashes and deadlines alike
    max_samples_per_worker: int = 500
    max_worker_rss_mb: float = 4096.0
    ray_address: str | None = None
    device: str = "cpu"  # recorded per shard in the manifest (datagen.device); not part of the identity
    variant: str | None = None  # the Mitsuba variant of `device` (datagen.device.variant_of)
    layout: str = "shared"  # local engine: "shared" or "render-process" (datagen.device.LAYOUTS)

    @property
    def shards_dir(self) -> Path:
        return Path(self.out) / SHARDS_DIR

    def shard_range(self, j: int) -> tuple[int, int]:
        """Samples [start, stop) of shard j."""
        return j * self.shard_size, min((j + 1) * self.shard_size, self.n)


class RunEvents:
    """What an engine reports while it runs; the service's summary and progress bar listen.

    stats: counters the engines add to (retries, crashes, timeouts, workers_recycled, workers_killed)."""

    def __init__(self, on_shard=None, on_samples=None):
        self.written: list[ShardInfo] = []
        self.busy: list[str] = []
        self.done_elsewhere: list[str] = []
        self.stats: dict = {}
        self._on_shard = on_shard
        self._on_samples = on_samples

    def shard_written(self, info: ShardInfo) -> None:
        self.written.append(info)
        if self._on_shard is not None:
            self._on_shard(info)

    def shard_busy(self, name: str) -> None:
        self.busy.append(name)

    def shard_done_elsewhere(self, name: str) -> None:
        self.done_elsewhere.append(name)

    def samples(self, k: int) -> None:
        if self._on_samples is not None:
            self._on_samples(k)


def shard_is_valid(shards_dir: Path, entry: dict | None) -> bool:
    """A recorded shard is kept iff its file exists with the recorded size and SHA-256 (which pins
    the row count recorded next to it)."""
    if not entry:
        return False
    p = Path(shards_dir) / entry["name"]
    try:
        if p.stat().st_size != entry["bytes"]:
            return False
    except FileNotFoundError:
        return False
    return sha256_file(p) == entry["sha256"]


def _check_identity(job: RunJob, m: dict | None) -> None:
    if m is None:  # the folder (or its manifest) went away: rm -r, an unmounted disk
        raise FileNotFoundError(errno.ENOENT, "manifest vanished", str(manifest.manifest_path(job.out)))
    if m.get("dataset") != job.dataset:
        raise StaleRunError(f"{manifest.manifest_path(job.out)}: the manifest now describes another dataset "
                            "(another run used --overwrite?) while this run was writing; this run stopped and "
                            "discarded its unfinished shard")


def claim_shard(job: RunJob, j: int) -> tuple[str, ShardLock | None]:
    """Take shard j for writing: ("claimed", lock), ("busy", None) or ("done", None) (see module doc)."""
    name = shard_name(j)
    path = job.shards_dir / name
    lock = ShardLock(path)
    if not lock.acquire():
        return "busy", None
    try:
        m = manifest.read(job.out)
        _check_identity(job, m)
        entry = m["shards"].get(name)
        if shard_is_valid(job.shards_dir, entry):
            lock.release()
            return "done", None
        remove_temporaries(path)
        if entry is not None or path.exists():
            manifest.forget_shard(job.out, name)
            path.unlink(missing_ok=True)
    except BaseException:
        lock.release()
        raise
    return "claimed", lock


def publish_shard(job: RunJob, writer: ShardWriter) -> ShardInfo:
    """Seal `writer`'s file and, under the manifest lock, check the identity, rename and record it."""
    info = writer.seal()
    try:
        manifest.record_shard(job.out, info, dataset=job.dataset, publish=writer.publish,
                              unpublish=lambda: writer.final_path.unlink(missing_ok=True), device=job.device)
    except manifest.ManifestError as e:
        writer.abort()
        raise StaleRunError(f"{e}; the dataset in {job.out} was replaced or damaged while this run was writing "
                            f"(another run used --overwrite?); this run stopped and discarded {info.name}") from None
    except BaseException:
        writer.abort()
        raise
    return info

