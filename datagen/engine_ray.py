"""Ray engine: one Ray task per shard, the same run contract (datagen.engine) as the local engine.

`ray.init(address=ADDR)` joins an existing cluster (`--ray-address`, or "auto"); without an address
a local Ray with `workers` CPUs starts (no dashboard). Each task claims its shard (`claim_shard`:
the lock, held only while the task runs), renders the shard's samples with a `SampleMaker` cached
in the Ray worker process (Ray reuses worker processes, so Mitsuba's kernels are compiled once per
process), streams them into a `ShardWriter` and publishes it (`publish_shard`: identity check,
rename, manifest record, under the manifest lock). Rows depend only on (seed, index), so the shards
are identical to a local run's. On a cluster, DIR must be on a filesystem every node mounts.

Deadline: the driver keeps at most as many tasks in flight as the cluster has slots, so a task
starts about when it is submitted, and waits with `ray.wait(timeout=...)` for the nearest deadline:
a task's deadline is the sample deadline (engine.Deadline, from the per-sample times the finished
tasks report) times its rows, plus the first-sample allowance for the process's start-up. A task
past it is cancelled with force (its worker process is killed, the kernel drops its shard lock) and
resubmitted; after `max_attempts` the run stops with a SampleError naming the shard's samples and
seed. A sample that raises is retried once inside the task; Ray retries a task whose worker died.

Device: on CUDA each task asks for a share of a GPU (`task_options`: num_gpus = 1 / RAY_TASKS_PER_GPU) and
renders with `cuda_ad_rgb`; the tasks in flight are bounded by the cluster's GPUs too (`task_slots`).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

_MAKERS: dict = {}


def _maker(spec_dict: dict, threads: int, variant: str | None = None):
    from datagen.sample import SampleMaker, SampleSpec

    key = (repr(sorted(spec_dict.items())), threads, variant)
    if key not in _MAKERS:
        renderer = None
        for (_, t, v), m in _MAKERS.items():  # reuse the Renderer of an earlier spec in this process
            if t == threads and v == variant:
                renderer = m.renderer
                break
        _MAKERS.clear()
        _MAKERS[key] = SampleMaker(SampleSpec.from_dict(spec_dict), renderer=renderer, threads=threads,
                                   variant=variant)
    return _MAKERS[key]


def task_options(job) -> dict:
    """Ray resources of one render task: `threads` CPUs, and on CUDA a share of a GPU
    (1 / datagen.device.RAY_TASKS_PER_GPU, as many tasks per GPU as the local engine's default workers)."""
    from datagen.device import RAY_TASKS_PER_GPU

    opts = {"num_cpus": job.threads, "max_retries": 1}
    if job.device == "cuda":
        opts["num_gpus"] = 1.0 / RAY_TASKS_PER_GPU
    return opts


def task_slots(job, resources: dict) -> int:
    """How many render tasks the cluster (`ray.cluster_resources()`) runs at once; on CUDA also bounded by its
    GPUs. A CUDA dataset on a cluster without GPUs raises DatagenError (its tasks would never start)."""
    from datagen.device import RAY_TASKS_PER_GPU
    from datagen.errors import DatagenError

    slots = max(1, int(resources.get("CPU", job.workers * job.threads)) // job.threads)
    if job.device == "cuda":
        gpus = float(resources.get("GPU", 0))
        if gpus < 1.0 / RAY_TASKS_PER_GPU:
            raise DatagenError("the Ray cluster has no GPU, and this dataset renders on cuda (--device cuda, or "
                               "recorded in its manifest); add GPU nodes or pass --device cpu")
        slots = min(slots, max(1, int(gpus * RAY_TASKS_PER_GPU)))
    return slots


def render_shard(job, j: int) -> dict:
    """Claim, render and publish shard j of `job` (a RunJob); returns {"status": "ok", "info": {...},
    "seconds": [per-sample s]}, or {"status": "busy" | "done"} (another run holds or finished it)."""
    from datagen.engine import claim_shard, publish_shard
    from datagen.writer import ShardWriter, shard_name

    status, lock = claim_shard(job, j)
    if status != "claimed":
        return {"status": status}
    try:
        maker = _maker(job.spec.to_dict(), job.threads, job.variant)
        start, stop = job.shard_range(j)
        writer = ShardWriter(job.shards_dir / shard_name(j), job.spec.sensor_models(), start, stop, job.row_group_size)
        seconds = []
        try:
            for i in range(start, stop):
                t0 = time.perf_counter()
                writer.add(maker.make_with_retry(i))
                seconds.append(time.perf_counter() - t0)
            info = publish_shard(job, writer)
        except BaseException:
            writer.abort()
            raise
    finally:
        lock.release()
    return {"status": "ok", "info": info.to_dict(), "seconds": seconds}


def _init_ray(address: str | None, num_cpus: int):
    import ray

    if ray.is_initialized():
        return ray
    if address:
        ray.init(address=address, log_to_driver=True)
    else:
        # A local Ray's workers inherit this environment: make the package importable even when it
        # runs from a source checkout rather than an installed wheel.
        root = str(Path(__file__).resolve().parent.parent)
        pp = os.environ.get("PYTHONPATH", "")
        if root not in pp.split(os.pathsep):
            os.environ["PYTHONPATH"] = root + (os.pathsep + pp if pp else "")
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)
    return ray


def run_shards(job, todo: list[int], events) -> None:
    """Render the shards `todo` of `job` as Ray tasks (run contract: datagen.engine)."""
    from datagen import seeding
    from datagen.errors import WriteFailed
    from datagen.sample import SampleError
    from datagen.writer import ShardInfo, shard_name

    ray = _init_ray(job.ray_address, job.workers * job.threads)
    started_here = not job.ray_address
    st = events.stats
    for k in ("retries", "timeouts", "crashes"):
        st.setdefault(k, 0)
    running: dict = {}  # future -> (shard j, deadline (monotonic), its length in s)
    try:
        task = ray.remote(render_shard).options(**task_options(job))
        slots = task_slots(job, ray.cluster_resources())
        queue = list(todo)
        attempts: dict[int, int] = {}
        durations: list[float] = []

        def submit(j: int) -> None:
            start, stop = job.shard_range(j)
            limit = job.deadline.first + job.deadline.seconds(durations) * (stop - start)
            if job.deadline.fixed is not None:
                limit = job.deadline.fixed * (stop - start)
            running[task.remote(job, j)] = (j, time.monotonic() + limit, limit)

        while queue or running:
            while queue and len(running) < slots:
                submit(queue.pop(0))
            nearest = min(d for _, d, _ in running.values())
            ready, _ = ray.wait(list(running), num_returns=1, timeout=max(0.0, nearest - time.monotonic()))
            if not ready:
                now = time.monotonic()
                for f, (j, d, limit) in list(running.items()):
                    if d > now:
                        continue
                    ray.cancel(f, force=True)
                    del running[f]
                    st["timeouts"] += 1
                    attempts[j] = attempts.get(j, 0) + 1
                    start, stop = job.shard_range(j)
                    if attempts[j] >= job.max_attempts:
                        raise SampleError(start, f"{shard_name(j)} (samples {start}..{stop - 1}, global seed "
                                                 f"{job.spec.seed}, scene seed of its first sample "
                                                 f"{seeding.derive(job.spec.seed, start).scene}) did not finish "
                                                 f"within its {limit:g} s deadline, {attempts[j]} attempts")
                    st["retries"] += 1
                    queue.insert(0, j)
                continue
            f = ready[0]
            j, _, _ = running.pop(f)
            try:
                res = ray.get(f)
            except ray.exceptions.RayTaskError as e:
                cause = getattr(e, "cause", None)
                if isinstance(cause, SampleError):
                    raise cause from None
                if isinstance(cause, OSError):
                    raise WriteFailed(job.shards_dir / shard_name(j), cause) from None
                if cause is not None and type(cause).__module__.startswith("datagen"):
                    raise cause from None
                raise RuntimeError(f"Ray task for {shard_name(j)} failed: {e}") from None
            if res["status"] == "busy":
                events.shard_busy(shard_name(j))
                continue
            if res["status"] == "done":
                events.shard_done_elsewhere(shard_name(j))
                continue
            durations.extend(res["seconds"])
            info = ShardInfo(**res["info"])
            events.samples(info.rows)
            events.shard_written(info)
    finally:
        for f in running:
            ray.cancel(f, force=True)
        if started_here:
            ray.shutdown()
