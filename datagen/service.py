"""`datagen render`: plan a sharded dataset, check everything, then render the missing shards.

The plan (`datagen.render_plan`: defaults, checks, the dataset identity and this run's shards) and the
output directory (`datagen.out_dir`: new, `--resume`, `--overwrite`) are their own modules; this one
runs the engine the request names (`datagen.engines`) and sums up the run. Every check (arguments,
scene config, sensor names, output directory, an existing dataset in DIR) runs before anything is
written, so a bad command leaves no trace.
"""

from __future__ import annotations

import errno
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from datagen import engines, manifest
from datagen.engine import RunEvents, shard_is_valid
from datagen.errors import (
    DatagenError,
    FaultError,
    InterruptedRun,
    WriteFailed,
    describe_os_error,
    fault_from_os_error,
    resume_command,
)
from datagen.manifest import ManifestError
from datagen.out_dir import finished_shards, prepare_dir, shards_to_do
from datagen.render_plan import (  # noqa: F401  (re-exported: the CLI and the benches take them from here)
    Plan,
    RenderRequest,
    available_cores,
    default_sensors,
    load_defaults,
    load_scene_config,
    plan,
)
from datagen.sample import SampleError
from datagen.worker_pool import warm_rate
from datagen.writer import ShardInfo

# The summary's warm rate must be backed by enough rows over a long enough interval. Arrival times are when
# the parent receives rows, and rows that queued meanwhile arrive microseconds apart: a 4-frame render with
# 2 workers once printed 82081.59 frames/s warm, 2 rows over the 24 us between arrivals 2 and 4. Up to one
# row per worker can fall either side of the window's ends, so WARM_MIN_ROWS_PER_WORKER = 4 warm rows per
# worker bound that counting error to a quarter of the rate; WARM_MIN_SPAN_S = 2 s keeps timer and
# scheduling jitter (milliseconds) under 1 % of the interval. Shorter runs print no warm rate.
WARM_MIN_ROWS_PER_WORKER = 4
WARM_MIN_SPAN_S = 2.0


def summary_warm_rate(arrivals: list[float], workers: int) -> float | None:
    """`worker_pool.warm_rate` (frames/s after every worker's first row) when at least
    WARM_MIN_ROWS_PER_WORKER x workers rows arrived after those first ones, over at least WARM_MIN_SPAN_S
    seconds; else None (the summary leaves it out)."""
    t = sorted(arrivals)
    k = max(1, min(int(workers), len(t) - 1))
    if len(t) - k < WARM_MIN_ROWS_PER_WORKER * max(1, int(workers)) or t[-1] - t[k - 1] < WARM_MIN_SPAN_S:
        return None
    return warm_rate(t, workers)


@dataclass
class Summary:
    out: Path
    samples_rendered: int = 0
    samples_kept: int = 0
    shards_written: int = 0
    shards_kept: int = 0
    shards_busy: list[str] = field(default_factory=list)
    bytes_written: int = 0
    seconds: float = 0.0
    retries: int = 0
    crashes: int = 0
    timeouts: int = 0
    workers_recycled: int = 0
    complete: bool = False
    engine: str = "local"
    workers: int = 1
    threads: int = 1
    warm_fps: float | None = None  # after every worker's first sample (`summary_warm_rate`); local engine

    def text(self) -> str:
        fps = self.samples_rendered / self.seconds if self.seconds > 0 else 0.0
        lines = [
            f"datagen render: {self.out}",
            f"  samples   {self.samples_rendered} rendered, {self.samples_kept} kept from earlier runs",
            f"  shards    {self.shards_written} written, {self.shards_kept} kept"
            + (f", {len(self.shards_busy)} busy in another run ({', '.join(self.shards_busy[:3])})"
               if self.shards_busy else ""),
            f"  bytes     {self.bytes_written / 2**20:.1f} MiB written"
            + (f" ({self.bytes_written / max(self.samples_rendered, 1) / 2**10:.0f} KiB/sample)"
               if self.samples_rendered else ""),
            f"  time      {self.seconds:.1f} s, {fps:.2f} frames/s ({self.engine}, {self.workers} workers x "
            f"{self.threads} threads)"
            + (f"; {self.warm_fps:.2f} frames/s warm (after each worker's first sample)" if self.warm_fps else ""),
            f"  failures  {self.retries} retried samples, {self.crashes} crashed workers, "
            f"{self.timeouts} samples past their deadline, {self.workers_recycled} workers recycled",
            f"  dataset   {'complete' if self.complete else 'incomplete'} "
            f"(manifest {self.out / manifest.MANIFEST_NAME})",
        ]
        return "\n".join(lines)


def _progress(p: Plan, total: int):
    from tqdm import tqdm

    disable = (not sys.stderr.isatty()) if p.req.progress is None else not p.req.progress
    return tqdm(total=total, unit="frame", desc=f"render {p.spec.scene}", disable=disable, smoothing=0.1,
                dynamic_ncols=True)


def render(req: RenderRequest, out_stream=None, err_stream=None) -> Summary:
    """Plan, check and run a `datagen render`; prints a one-screen summary.

    Raises DatagenError for every user error and fault, each one line with the path, the cause and
    the command that continues: FaultError (disk full, read-only or vanished folder), StaleRunError
    (the dataset was replaced meanwhile), InterruptedRun (SIGTERM/SIGINT, raised by the CLI's signal
    handler); SampleError when a sample fails all its attempts. Finished shards are always kept."""
    err = err_stream or sys.stderr
    p = plan(req)
    recorded = [k for k, v in (("scene defaults", p.spec.scene_defaults), ("sensors", p.spec.sensor_dicts)) if v]
    if recorded:
        print(f"datagen render: {p.out} was made with other {' and '.join(recorded)} than today's files; going on "
              "with those its manifest recorded, so its rows stay as they were", file=err)
    from datagen.device import CUDA_VARIANT

    what = f"cuda ({CUDA_VARIANT})" if p.device == "cuda" else "cpu (llvm_ad_rgb)"
    print(f"datagen render: device {what}: {p.device_note}; layout {p.layout}", file=out_stream or sys.stdout,
          flush=True)  # stdout: a fault's own message stays the one line on stderr
    argv = req.argv or manifest.argv_now()
    t0 = time.perf_counter()
    summary = Summary(out=p.out, engine=req.engine, workers=p.workers, threads=p.threads)
    bar = None

    def on_shard(info: ShardInfo) -> None:
        summary.shards_written += 1
        summary.bytes_written += info.bytes

    def on_samples(k: int) -> None:
        summary.samples_rendered += k
        bar.update(k)

    events = RunEvents(on_shard=on_shard, on_samples=on_samples)
    try:
        try:
            prepare_dir(p, err)
            todo = shards_to_do(p, summary)
        except OSError as e:
            raise FaultError(f"{describe_os_error(e)}; nothing of this run was written; fix the cause and run "
                             "the same command again") from None
        n_todo = sum(p.shard_range(j)[1] - p.shard_range(j)[0] for j in todo)
        bar = _progress(p, n_todo)
        if todo:
            engines.run(req.engine, p.job(), todo, events)
    except WriteFailed as e:
        raise fault_from_os_error(e.error, e.path, finished_shards(p.out), argv) from None
    except InterruptedRun as e:
        raise InterruptedRun(f"{e}; {finished_shards(p.out)} finished shard(s) in {p.out} are kept; "
                             f"continue with: {resume_command(argv)}", e.signum) from None
    except OSError as e:  # a manifest update or a claim hit the fault
        if e.errno in (errno.EINTR,):
            raise
        raise fault_from_os_error(e, getattr(e, "filename", None) or p.out, finished_shards(p.out), argv) from None
    finally:
        if bar is not None:
            bar.close()
        summary.seconds = time.perf_counter() - t0
        st = events.stats
        summary.retries += st.get("retries", 0)
        summary.crashes += st.get("crashes", 0)
        summary.timeouts += st.get("timeouts", 0)
        summary.workers_recycled += st.get("workers_recycled", 0)
        summary.warm_fps = summary_warm_rate(st.get("completed_at", []), p.workers)
        summary.shards_busy = list(events.busy)
        summary.shards_kept += len(events.done_elsewhere)
        try:
            m = manifest.read(p.out)
        except (ManifestError, OSError):
            m = None
        summary.complete = bool(m and m.get("complete"))
    print(summary.text(), file=out_stream or sys.stdout)
    return summary


__all__ = ["DatagenError", "RenderRequest", "SampleError", "Summary", "plan", "render", "default_sensors",
           "shard_is_valid"]
