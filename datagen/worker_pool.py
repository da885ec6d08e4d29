"""The local engine's worker pool: spawned processes that render samples of one SampleSpec, rows
handed back in the order asked for, with the fault handling described in datagen.engine_local.

Each worker has its own task pipe and result pipe (a reader thread per worker in the parent moves
its messages into one in-process queue; a row's arrays follow its message raw, see
datagen.row_wire); the parent enforces the per-sample deadline from the worker's messages ("ready",
"start" of a sample, its answer), bounds what is handed out to `workers x prefetch` positions, and
replaces, retires or kills workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator

from datagen import row_wire, seeding
from datagen.deadline import Deadline
from datagen.sample import SampleError, SampleSpec
from datagen.worker_process import worker_main

MAX_ATTEMPTS = 2  # first try + one retry
RETIRE_GRACE_S = 30.0  # a retired worker has this long to exit before it is killed
STOP_GRACE_S = 5.0
POLL_S = 0.25  # how often the parent checks deadlines and worker liveness


def warm_rate(arrivals: list[float], workers: int) -> float | None:
    """Samples per second once every worker has delivered its first sample (spawn, imports, kernel
    compile and the first frame excluded): (n - w) / (t_n - t_w) over the sorted arrival times
    (`stats["completed_at"]`) with w = min(workers, n - 1). None with fewer than two arrivals. A worker
    recycled later still counts its start-up: that is part of a long run's rate."""
    t = sorted(arrivals)
    if len(t) < 2:
        return None
    k = max(1, min(int(workers), len(t) - 1))
    return (len(t) - k) / max(t[-1] - t[k - 1], 1e-9)


def _reader(wid: int, conn, inbox: queue.Queue) -> None:
    """Parent-side thread: move one worker's messages into the shared in-process inbox. It owns the
    result pipe and closes it itself, so the fd is never closed (and reused) under a blocked recv."""
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the worker exited or died, possibly halfway through a message
                inbox.put((wid, ("eof", None, None)))
                return
            except Exception as e:  # a message cut off mid-pickle by a dying worker  # noqa: BLE001
                inbox.put((wid, ("eof", None, f"unreadable message ({type(e).__name__})")))
                return
            if msg[0] == "ok":
                header, seconds = msg[2]
                try:
                    msg = ("ok", msg[1], (row_wire.read_blobs(conn.fileno(), header), seconds))
                except (EOFError, OSError):  # died while sending the row's arrays
                    inbox.put((wid, ("eof", None, "row cut off mid-send")))
                    return
            inbox.put((wid, msg))
    finally:
        conn.close()


class _Worker:
    """One spawned worker process, its private channels and the samples assigned to it."""

    def __init__(self, ctx, wid: int, config: dict, inbox: queue.Queue):
        self.wid = wid
        task_r, self.tasks = ctx.Pipe(duplex=False)
        self.results, result_w = ctx.Pipe(duplex=False)
        row_wire.enlarge_pipe(self.results.fileno())
        self.pending: deque[int] = deque()  # assigned, not yet answered, in assignment order
        self.current: tuple[int, float] | None = None  # (index, monotonic start) of the sample it works on
        self.answered = 0
        self.ready = False  # its SampleMaker is built (Mitsuba imported, renderer set up)
        self.last_heard = time.monotonic()  # its last message (or its start)
        self.retiring_since: float | None = None
        self.proc = ctx.Process(target=worker_main, kwargs=dict(config, wid=wid, tasks=task_r, results=result_w),
                                daemon=True, name=f"datagen-worker-{wid}")
        self.proc.start()
        # The child holds its own copies now; closing ours makes a dying child show up as EOF.
        task_r.close()
        result_w.close()
        self.reader = threading.Thread(target=_reader, args=(wid, self.results, inbox), daemon=True,
                                       name=f"datagen-reader-{wid}")
        self.reader.start()

    def assign(self, index: int) -> bool:
        try:
            self.tasks.send(index)
        except (BrokenPipeError, OSError):
            return False  # died meanwhile; its EOF is on the way
        if not self.pending and self.current is None:
            self.last_heard = time.monotonic()  # idle until now: the clock starts with this task
        self.pending.append(index)
        return True

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5.0)

    def stop(self, grace: float) -> bool:
        """Ask to exit; kill after `grace` seconds. Returns True when it had to be killed."""
        try:
            self.tasks.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(grace)
        killed = self.proc.is_alive()
        if killed:
            self.kill()
        self.close()
        return killed

    def close(self) -> None:
        try:
            self.tasks.close()
        except OSError:
            pass


class WorkerPool:
    """Render samples of one spec on spawned workers; `rows(indices)` yields them in that order.

    variant: the workers' Mitsuba variant (`datagen.device.variant_of`). layout: "shared" (each worker renders)
    or "render-process" (one render process, with `threads` Dr.Jit threads, renders for the workers, which run
    the sensors, encoding and rows: `datagen.render_process`; restarted when it dies, stats
    "render_process_restarts")."""

    def __init__(self, spec: SampleSpec, workers: int, threads: int | None = None, max_samples: int = 500,
                 max_rss_mb: float = 4096.0, prefetch: int = 2, deadline: Deadline | None = None,
                 max_attempts: int = MAX_ATTEMPTS, stats: dict | None = None, variant: str | None = None,
                 layout: str = "shared"):
        if layout not in ("shared", "render-process"):
            raise ValueError(f"layout must be 'shared' or 'render-process', got {layout!r}")
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if prefetch < 1:
            raise ValueError(f"prefetch must be >= 1, got {prefetch}")
        self.spec = spec
        self.n_workers = int(workers)
        self.prefetch = int(prefetch)
        self.window = self.n_workers * self.prefetch
        self.deadline = deadline or Deadline()
        self.max_attempts = int(max_attempts)
        self.st = stats if stats is not None else {}
        for k in ("retries", "workers_started", "workers_recycled", "crashes", "timeouts", "workers_killed"):
            self.st.setdefault(k, 0)
        self._ctx = mp.get_context("spawn")
        self._inbox: queue.Queue = queue.Queue()
        self._config = {"spec_dict": spec.to_dict(), "threads": threads, "max_samples": max_samples,
                        "max_rss_mb": max_rss_mb, "parent_pid": os.getpid(), "variant": variant}
        self._render = None
        if layout == "render-process":
            from datagen.render_process import RenderProcess

            self._render = RenderProcess(self._ctx, variant, threads)
            self._config["render"] = self._render.connect_info()
            self.st.setdefault("render_process_restarts", 0)
        self._pool: dict[int, _Worker] = {}
        self._retired: list[_Worker] = []
        self._next_wid = 0
        self._durations: list[float] = []
        self._init_failures = 0

    # -- workers ------------------------------------------------------------------------------------
    def _spawn(self) -> None:
        self._check_render()
        self._pool[self._next_wid] = _Worker(self._ctx, self._next_wid, self._config, self._inbox)
        self._next_wid += 1
        self.st["workers_started"] += 1

    def _check_render(self) -> None:
        """Render-process layout: (re)start the render process when it is not running. The samples that were
        waiting on a dead one fail that attempt in their workers and are retried."""
        if self._render is not None and self._render.ensure() and self._render.starts > 1:
            self.st["render_process_restarts"] += 1

    def _reap_retired(self, force: bool = False) -> None:
        now = time.monotonic()
        for w in list(self._retired):
            if not w.proc.is_alive():
                w.proc.join(0)
                w.close()
                self._retired.remove(w)
            elif force or now - w.retiring_since > RETIRE_GRACE_S:
                w.kill()  # retired but still there (stuck in a C++ destructor, say): it may hold GiBs
                w.close()
                self.st["workers_killed"] += 1
                self._retired.remove(w)

    def close(self, grace: float = STOP_GRACE_S) -> None:
        """Stop every worker (killing the ones that do not exit within `grace` seconds)."""
        for w in self._pool.values():
            try:
                w.tasks.send(None)
            except (OSError, ValueError):
                pass
        end = time.monotonic() + grace
        for w in list(self._pool.values()):
            w.proc.join(max(0.0, end - time.monotonic()))
            if w.proc.is_alive():
                w.kill()
                self.st["workers_killed"] += 1
            w.close()
        self._pool.clear()
        self._reap_retired(force=True)
        if self._render is not None:
            self._render.close(grace)

    # -- the run ------------------------------------------------------------------------------------
    def _seed_text(self, index: int) -> str:
        s = seeding.derive(self.spec.seed, index)
        return f"global seed {self.spec.seed}, scene seed {s.scene}, render seed {s.render}"

    def rows(self, indices: Iterable[int]) -> Iterator[dict]:
        """Yield the rows of `indices` (any iterable, read lazily) in that order."""
        source = iter(indices)
        exhausted = False
        order: deque[int] = deque()  # handed-out positions, oldest first (the window)
        todo: deque[int] = deque()  # handed out but (re)waiting for a worker
        attempts: dict[int, int] = {}
        done: dict[int, dict] = {}

        def requeue(index: int, counts: bool, why: str) -> None:
            if counts:
                attempts[index] = attempts.get(index, 0) + 1
                if attempts[index] >= self.max_attempts:
                    raise SampleError(index, f"{why} ({attempts[index]} attempts; {self._seed_text(index)})")
                self.st["retries"] += 1
            todo.appendleft(index)

        def write_off(wid: int, why: str, charge_oldest: bool) -> None:
            w = self._pool.pop(wid)
            w.kill()
            w.close()
            cur = w.current[0] if w.current else (w.pending[0] if (w.pending and charge_oldest) else None)
            for idx in reversed(list(w.pending)):
                requeue(idx, counts=(idx == cur), why=why)
            w.pending.clear()

        def feed() -> None:
            nonlocal exhausted
            while not exhausted and len(order) < self.window:  # new positions, never past the window
                try:
                    idx = next(source)
                except StopIteration:
                    exhausted = True
                    break
                order.append(idx)
                todo.append(idx)
            while todo and len(self._pool) < self.n_workers:
                self._spawn()
            for w in list(self._pool.values()):
                while todo and w.retiring_since is None and len(w.pending) < self.prefetch:
                    idx = todo.popleft()
                    if not w.assign(idx):
                        todo.appendleft(idx)
                        break

        def check_deadlines() -> None:
            # Measured from the worker's last message: its "start" of the current sample, or its last
            # answer when it should have started the next one (a worker stopped while idle counts too).
            limit = self.deadline.seconds(self._durations)
            now = time.monotonic()
            for wid, w in list(self._pool.items()):
                if not w.pending:
                    continue
                # start-up and a worker's first sample (imports, kernel compile) get the start-up allowance
                allowed = limit if (w.ready and w.answered) else max(limit, self.deadline.startup)
                if now - w.last_heard > allowed:
                    self.st["timeouts"] += 1
                    write_off(wid, f"no result within the {allowed:g} s per-sample deadline (worker killed)", True)

        def handle(wid: int, kind: str, index, payload) -> None:
            w = self._pool.get(wid)
            if w is None:
                return  # a late message of a worker already written off; its samples were requeued
            w.last_heard = time.monotonic()
            if kind == "ready":
                w.ready = True
            elif kind == "start":
                w.current = (index, time.monotonic())
            elif kind in ("ok", "error"):
                if index not in w.pending:
                    return
                w.pending.remove(index)
                w.current = None
                w.answered += 1
                self._init_failures = 0
                if kind == "ok":
                    row, seconds = payload
                    attempts.pop(index, None)
                    done[index] = row
                    self._durations.append(float(seconds))
                    del self._durations[:-256]
                    self.st.setdefault("completed_at", []).append(time.perf_counter())
                else:
                    last = payload.strip().splitlines()[-1] if payload.strip() else "error"
                    self.st.setdefault("tracebacks", {})[index] = payload
                    requeue(index, counts=True, why=last)
            elif kind == "retire":
                w.retiring_since = time.monotonic()
                for idx in reversed(list(w.pending)):
                    requeue(idx, counts=False, why="")
                w.pending.clear()
                self._retired.append(self._pool.pop(wid))
                self.st["workers_recycled"] += 1
            elif kind == "init_error":
                raise RuntimeError(f"worker {wid} could not start: {payload}")
            elif kind == "eof":  # died (a worker that retired is no longer in the pool)
                w.proc.join(1.0)
                self.st["crashes"] += 1
                if w.answered == 0 and w.current is None:
                    self._init_failures += 1
                    if self._init_failures > 3:
                        raise RuntimeError(f"worker processes keep dying before their first sample "
                                           f"(last exit code {w.proc.exitcode})")
                write_off(wid, f"worker process died (exit code {w.proc.exitcode}"
                          + (f", {payload}" if payload else "") + ")", w.answered > 0 or w.current is not None)

        while True:
            while order and order[0] in done:
                idx = order.popleft()
                yield done.pop(idx)
            feed()
            if exhausted and not order:
                return
            try:
                wid, (kind, index, payload) = self._inbox.get(timeout=POLL_S)
            except queue.Empty:
                pass
            else:
                handle(wid, kind, index, payload)
                while True:  # drain what arrived meanwhile before the (cheap) checks
                    try:
                        wid, (kind, index, payload) = self._inbox.get_nowait()
                    except queue.Empty:
                        break
                    handle(wid, kind, index, payload)
            check_deadlines()
            if self._pool:
                self._check_render()
            self._reap_retired()
