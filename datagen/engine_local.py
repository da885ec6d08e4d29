"""Local engine: a pool of spawned worker processes that render samples, results in index order.

Each worker process builds one `SampleMaker` (so one `datagen.mitsuba.renderer.Renderer`: Mitsuba's kernels
are compiled once per worker, not per frame) with `threads` Dr.Jit threads; the caller picks
workers x threads <= cores. Workers are *spawned* (not forked) because Dr.Jit/LLVM thread pools do
not survive fork.

Faults, and why none of them can stall the run:
- Channels: every worker has its own task pipe and its own result pipe, read in the parent by one
  reader thread per worker. A worker killed while it sends (the OOM killer) breaks only its own
  pipe; nothing is shared, so no lock is left held for the others.
- Deadline: a worker announces each sample when it starts it; a sample still unanswered after the
  `Deadline` (datagen.deadline) gets its worker SIGKILLed and replaced, and the sample retried.
- Retries: a sample that raises, whose worker dies, or that passes its deadline costs one attempt;
  after `max_attempts` the run stops with `SampleError` naming the index and the seeds.
- Memory: samples are handed out only inside a window of `workers x prefetch` positions after the
  oldest unyielded one, so at most that many rows wait in memory, in flight or in the reorder
  buffer, even while one sample hangs. A worker retires itself after `max_samples` samples or when
  its RSS exceeds `max_rss_mb` (psutil); a retired worker that does not exit within a grace period
  is killed.
- Interrupts: workers ignore SIGINT (a Ctrl-C reaches the whole process group; the parent decides)
  and die with the parent (PR_SET_PDEATHSIG), so a killed `datagen render` leaves no orphans.

The pool itself lives in datagen.worker_pool. `run_shards` is this engine's side of the run
contract (datagen.engine): it claims shards lazily as their first sample is handed out, so shard
locks are held only for shards in flight.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

from datagen.deadline import Deadline
from datagen.engine import RunEvents, RunJob, claim_shard, publish_shard
from datagen.errors import WriteFailed
from datagen.sample import SampleSpec
from datagen.worker_pool import MAX_ATTEMPTS, STOP_GRACE_S, WorkerPool
from datagen.writer import ShardLock, ShardWriter, shard_name

__all__ = ["MAX_ATTEMPTS", "WorkerPool", "render_samples", "run_shards"]


def render_samples(spec: SampleSpec, indices: Iterable[int], workers: int, threads: int | None = None,
                   max_samples: int = 500, max_rss_mb: float = 4096.0, prefetch: int = 2,
                   stats: dict | None = None, deadline: Deadline | None = None,
                   max_attempts: int = MAX_ATTEMPTS, variant: str | None = None,
                   layout: str = "shared") -> Iterator[dict]:
    """Yield the rows of `indices` in that order, rendered by `workers` spawned processes. Their large
    binary values are read-only memoryviews into one buffer per row (datagen.row_wire): equal to the
    `bytes` a worker made, readable by numpy / Arrow / QOI as they are.

    stats (optional dict) receives counters: retries, workers_started, workers_recycled, crashes,
    timeouts, workers_killed, and completed_at (time.perf_counter() of each sample's arrival).
    variant: the Mitsuba variant (`datagen.device.variant_of`); layout: "shared" or "render-process"
    (`datagen.worker_pool.WorkerPool`)."""
    pool = WorkerPool(spec, workers, threads, max_samples, max_rss_mb, prefetch, deadline, max_attempts, stats,
                      variant=variant, layout=layout)
    grace = STOP_GRACE_S
    try:
        yield from pool.rows(indices)
    except BaseException:
        grace = 0.5  # an error or an interrupt: the rows in flight are not wanted
        raise
    finally:
        pool.close(grace)


def run_shards(job: RunJob, todo: list[int], events: RunEvents) -> None:
    """The local engine's shard loop (run contract: datagen.engine)."""
    locks: dict[int, ShardLock] = {}

    def indices() -> Iterator[int]:
        for j in todo:
            status, lock = claim_shard(job, j)
            if status == "busy":
                events.shard_busy(shard_name(j))
                continue
            if status == "done":
                events.shard_done_elsewhere(shard_name(j))
                continue
            locks[j] = lock
            yield from range(*job.shard_range(j))

    writer: ShardWriter | None = None
    models = job.spec.sensor_models()
    rows = render_samples(job.spec, indices(), workers=job.workers, threads=job.threads,
                          max_samples=job.max_samples_per_worker, max_rss_mb=job.max_worker_rss_mb,
                          stats=events.stats, deadline=job.deadline, max_attempts=job.max_attempts,
                          variant=job.variant, layout=job.layout)
    try:
        for row in rows:
            j = row["index"] // job.shard_size
            if writer is None:
                start, stop = job.shard_range(j)
                path = job.shards_dir / shard_name(j)
                try:
                    writer = ShardWriter(path, models, start, stop, job.row_group_size)
                except OSError as e:
                    raise WriteFailed(path, e) from e
            try:
                writer.add(row)
            except OSError as e:
                raise WriteFailed(writer.tmp_path, e) from e
            events.samples(1)
            if writer.is_full:
                try:
                    info = publish_shard(job, writer)
                except OSError as e:
                    raise WriteFailed(e.filename or writer.tmp_path, e) from e
                writer = None
                locks.pop(j).release()
                events.shard_written(info)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        rows.close()  # stops the worker processes now, not at garbage collection
        for lock in locks.values():
            lock.release()
