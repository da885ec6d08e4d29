"""Ray engine: one Ray task per shard, writing with the same `ShardWriter` as the local engine.

`ray.init(address=ADDR)` joins an existing cluster (`--ray-address`, or "auto"); without an address
a local Ray with `workers` CPUs starts (no dashboard). Each task takes the shard's lock, renders the
shard's samples with a `SampleMaker` cached in the Ray worker process (Ray reuses worker processes,
so Mitsuba's kernels are compiled once per process), streams them into the shard file and returns
the `ShardInfo`; the driver records it in the manifest. Rows depend only on (seed, index), so the
shards are identical to a local run's. On a cluster, DIR must be on a filesystem every node mounts.
Ray retries a task whose worker died once (`max_retries=1`); a sample that raises is retried once
inside the task, then the task (and the run) fails with the sample's index.
"""

from __future__ import annotations

import os
from pathlib import Path

_MAKERS: dict = {}


def _maker(spec_dict: dict, threads: int):
    from datagen.sample import SampleMaker, SampleSpec

    key = (repr(sorted(spec_dict.items())), threads)
    if key not in _MAKERS:
        renderer = None
        for (_, t), m in _MAKERS.items():  # reuse the Renderer of an earlier spec in this process
            if t == threads:
                renderer = m.renderer
                break
        _MAKERS.clear()
        _MAKERS[key] = SampleMaker(SampleSpec.from_dict(spec_dict), renderer=renderer, threads=threads)
    return _MAKERS[key]


def render_shard(spec_dict: dict, threads: int, shards_dir: str, name: str, start: int, stop: int,
                 row_group_size: int) -> dict:
    """Render samples [start, stop) into shards_dir/name; returns {"status": "ok", "info": {...}} or
    {"status": "busy"} when another run holds the shard's lock."""
    from datagen.writer import ShardLock, ShardWriter, remove_temporaries

    maker = _maker(spec_dict, threads)
    path = Path(shards_dir) / name
    lock = ShardLock(path)
    if not lock.acquire():
        return {"status": "busy", "name": name}
    try:
        remove_temporaries(path)
        writer = ShardWriter(path, maker.spec.sensor_models(), start, stop, row_group_size)
        try:
            for i in range(start, stop):
                writer.add(maker.make_with_retry(i))
            info = writer.commit()
        except BaseException:
            writer.abort()
            raise
    finally:
        lock.release()
    return {"status": "ok", "info": info.to_dict()}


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


def run_ray(p, todo: list[int], summary, bar, on_shard) -> None:
    """Render the shards `todo` of plan `p` as Ray tasks; `on_shard(ShardInfo)` per finished shard."""
    from datagen.sample import SampleError
    from datagen.writer import ShardInfo, shard_name

    ray = _init_ray(p.req.ray_address, p.workers * p.threads)
    started_here = not p.req.ray_address
    try:
        task = ray.remote(render_shard).options(num_cpus=p.threads, max_retries=1)
        spec = p.spec.to_dict()
        futures = {}
        for j in todo:
            start, stop = p.shard_range(j)
            f = task.remote(spec, p.threads, str(p.shards_dir), shard_name(j), start, stop, p.row_group_size)
            futures[f] = (j, stop - start)
        pending = list(futures)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            j, rows = futures[ready[0]]
            try:
                res = ray.get(ready[0])
            except ray.exceptions.RayTaskError as e:
                cause = e.cause if isinstance(getattr(e, "cause", None), SampleError) else None
                for f in pending:
                    ray.cancel(f, force=True)
                if cause is not None:
                    raise cause from None
                raise RuntimeError(f"Ray task for {shard_name(j)} failed: {e}") from None
            if res["status"] == "busy":
                summary.shards_busy.append(res["name"])
                continue
            on_shard(ShardInfo(**res["info"]))
            summary.samples_rendered += rows
            bar.update(rows)
    finally:
        if started_here:
            ray.shutdown()
