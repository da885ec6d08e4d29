"""Inside one worker process of the local engine's pool (datagen.worker_pool is the parent's side):
build the sample maker, then render the indices the task pipe sends, each answered on the result
pipe as a message ("ready", "start", "ok" + the row's raw arrays, "error", "retire"), until the
parent sends None, dies, or the worker has made `max_samples` samples or outgrown `max_rss_mb`."""

from __future__ import annotations

import os
import signal
import time
import traceback

from datagen import row_wire
from datagen.child_process import die_with_parent
from datagen.sample import SampleSpec


def _next_task(tasks, parent_pid: int):
    while True:
        if tasks.poll(2.0):
            try:
                return tasks.recv()
            except (EOFError, OSError):
                os._exit(1)  # the parent closed our channel: it is gone or has written us off
        if os.getppid() != parent_pid:
            os._exit(1)


def worker_main(wid: int, spec_dict: dict, threads: int | None, tasks, results, max_samples: int,
                 max_rss_mb: float, parent_pid: int, variant: str | None = None, render: tuple | None = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)
    import psutil

    from datagen.sample import SampleMaker

    try:
        # Renderer(threads=...) calls dr.set_thread_count: workers x threads <= cores. In the render-process
        # layout (`render`: its address and key) the frames come from there (datagen.render_process).
        renderer = None
        if render is not None:
            from datagen.render_process import RemoteRenderer

            renderer = RemoteRenderer(*render)
        maker = SampleMaker(SampleSpec.from_dict(spec_dict), renderer=renderer, threads=threads, variant=variant)
    except BaseException:
        results.send(("init_error", None, traceback.format_exc()))
        return
    results.send(("ready", None, None))
    proc = psutil.Process()
    done = 0
    while True:
        index = _next_task(tasks, parent_pid)
        if index is None:
            return
        results.send(("start", index, None))
        t0 = time.perf_counter()
        try:
            row = maker.make(index)
        except Exception:
            results.send(("error", index, traceback.format_exc(limit=8)))
        else:
            header, blobs = row_wire.split(row)
            results.send(("ok", index, (header, time.perf_counter() - t0)))
            row_wire.write_blobs(results.fileno(), blobs)  # raw, right behind its header (row_wire)
        done += 1
        rss_mb = proc.memory_info().rss / 2**20
        if done >= max_samples or rss_mb > max_rss_mb:
            results.send(("retire", None, f"{done} samples, RSS {rss_mb:.0f} MiB"))
            return
