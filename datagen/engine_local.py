"""Local engine: a pool of spawned worker processes that render samples, results in index order.

Each worker process builds one `SampleMaker` (so one `datagen.render.Renderer`: Mitsuba's kernels
are compiled once per worker, not per frame) with `threads` Dr.Jit threads; the caller picks
workers x threads <= cores. Workers are *spawned* (not forked) because Dr.Jit/LLVM thread pools do
not survive fork.

Memory stays flat: the parent keeps at most `prefetch` samples in flight per worker (so at most
workers x prefetch rows wait in memory), and a worker retires itself after `max_samples` samples or
when its RSS exceeds `max_rss_mb` (psutil); the parent then starts a fresh one. A sample that raises
is retried once (on whichever worker is free); a worker that dies (segfault, OOM kill) costs its
current sample one attempt and is replaced. A second failure of the same sample raises SampleError.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import time
import traceback
from collections import deque
from collections.abc import Iterator

from datagen.sample import SampleError, SampleSpec

MAX_ATTEMPTS = 2  # first try + one retry


def _die_with_parent(parent_pid: int) -> None:
    """Linux: ask the kernel to SIGKILL this worker when its parent dies (a SIGKILLed `datagen render`
    must not leave orphan renderers behind); elsewhere the task loop polls the parent pid."""
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # parent died before prctl took effect
        os._exit(1)


def _next_task(tasks, parent_pid: int):
    while True:
        try:
            return tasks.get(timeout=2.0)
        except queue.Empty:
            if os.getppid() != parent_pid:
                os._exit(1)


def _worker_main(wid: int, spec_dict: dict, threads: int | None, tasks, results, max_samples: int,
                 max_rss_mb: float, parent_pid: int) -> None:
    import psutil

    _die_with_parent(parent_pid)

    from datagen.sample import SampleMaker

    try:
        # Renderer(threads=...) calls dr.set_thread_count: workers x threads <= cores
        maker = SampleMaker(SampleSpec.from_dict(spec_dict), threads=threads)
    except BaseException:
        results.put(("init_error", wid, None, traceback.format_exc()))
        return
    proc = psutil.Process()
    done = 0
    while True:
        index = _next_task(tasks, parent_pid)
        if index is None:
            return
        try:
            row = maker.make(index)
            results.put(("ok", wid, index, row))
        except Exception:
            results.put(("error", wid, index, traceback.format_exc(limit=8)))
        done += 1
        rss_mb = proc.memory_info().rss / 2**20
        if done >= max_samples or rss_mb > max_rss_mb:
            results.put(("retire", wid, None, f"{done} samples, RSS {rss_mb:.0f} MiB"))
            return


class _Worker:
    """One spawned worker process, its private task queue and the samples assigned to it."""

    def __init__(self, ctx, wid: int, config: dict, results):
        self.wid = wid
        self.tasks = ctx.Queue()
        self.pending: deque[int] = deque()  # assigned, not yet answered, in assignment order
        self.retiring = False
        self.proc = ctx.Process(target=_worker_main, kwargs=dict(config, wid=wid, tasks=self.tasks, results=results),
                                daemon=True, name=f"datagen-worker-{wid}")
        self.proc.start()

    def assign(self, index: int) -> None:
        self.pending.append(index)
        self.tasks.put(index)

    def stop(self, timeout: float = 10.0) -> None:
        try:
            self.tasks.put(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)


def render_samples(spec: SampleSpec, indices: list[int], workers: int, threads: int | None = None,
                   max_samples: int = 500, max_rss_mb: float = 4096.0, prefetch: int = 2,
                   stats: dict | None = None) -> Iterator[dict]:
    """Yield the rows of `indices` in that order, rendered by `workers` spawned processes.

    stats (optional dict) receives counters: retries, workers_started, workers_recycled, crashes, and
    completed_at (time.perf_counter() of each sample's arrival, in arrival order)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    st = stats if stats is not None else {}
    for k in ("retries", "workers_started", "workers_recycled", "crashes"):
        st.setdefault(k, 0)
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    config = {"spec_dict": spec.to_dict(), "threads": threads, "max_samples": max_samples,
              "max_rss_mb": max_rss_mb, "parent_pid": os.getpid()}
    todo: deque[int] = deque(indices)
    attempts: dict[int, int] = {}
    done: dict[int, dict] = {}
    pool: dict[int, _Worker] = {}
    next_wid = 0

    def spawn() -> None:
        nonlocal next_wid
        pool[next_wid] = _Worker(ctx, next_wid, config, results)
        next_wid += 1
        st["workers_started"] += 1

    def requeue(index: int, counts: bool, why: str) -> None:
        if counts:
            attempts[index] = attempts.get(index, 0) + 1
            if attempts[index] >= MAX_ATTEMPTS:
                raise SampleError(index, why)
            st["retries"] += 1
        todo.appendleft(index)

    def feed() -> None:
        for w in pool.values():
            while not w.retiring and todo and len(w.pending) < prefetch:
                w.assign(todo.popleft())

    def reap_crashed() -> None:
        # exit code 0 = a worker that retired and whose "retire" message is still in the queue
        for wid, w in list(pool.items()):
            if w.retiring or w.proc.is_alive() or w.proc.exitcode == 0:
                continue
            st["crashes"] += 1
            lost = list(w.pending)
            del pool[wid]
            for k, idx in enumerate(reversed(lost)):
                # only the sample it was working on (the oldest assigned) is charged an attempt
                requeue(idx, counts=(k == len(lost) - 1), why=f"worker process died (exit code {w.proc.exitcode})")
            if todo:
                spawn()

    try:
        for _ in range(min(workers, max(len(indices), 1))):
            spawn()
        want = 0
        while want < len(indices):
            while indices[want] in done:
                yield done.pop(indices[want])
                want += 1
                if want == len(indices):
                    return
            feed()
            try:
                kind, wid, index, payload = results.get(timeout=1.0)
            except queue.Empty:
                reap_crashed()
                continue
            w = pool.get(wid)
            if kind == "init_error":
                raise RuntimeError(f"worker {wid} could not start: {payload}")
            if kind in ("ok", "error"):
                if w is None or index not in w.pending:
                    continue  # late answer of a worker already written off; its sample was requeued
                w.pending.remove(index)
                if kind == "ok":
                    attempts.pop(index, None)
                    done[index] = payload
                    st.setdefault("completed_at", []).append(time.perf_counter())
                else:
                    last = payload.strip().splitlines()[-1] if payload.strip() else "error"
                    st.setdefault("tracebacks", {})[index] = payload
                    requeue(index, counts=True, why=last)
            elif kind == "retire" and w is not None:
                w.retiring = True
                for idx in reversed(list(w.pending)):
                    requeue(idx, counts=False, why="")
                w.pending.clear()
                w.proc.join(30.0)
                del pool[wid]
                st["workers_recycled"] += 1
                if todo:
                    spawn()
            reap_crashed()
    finally:
        for w in pool.values():
            w.stop()
        results.close()
