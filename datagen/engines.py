"""The engines by name: the service picks one ("local" or "ray") and hands it a run.

Above the engines (each implements the run contract of `datagen.engine`), so the contract module
never imports the engines that import it. An engine is imported only when it is picked: the Ray one
needs `ray`, the local one spawns worker processes.
"""

from __future__ import annotations

from datagen.engine import RunEvents, RunJob


def run(engine: str, job: RunJob, todo: list[int], events: RunEvents) -> None:
    """Render shards `todo` of `job` with engine "local" or "ray"."""
    if engine == "local":
        from datagen.engine_local import run_shards
    elif engine == "ray":
        from datagen.engine_ray import run_shards
    else:
        raise ValueError(f"unknown engine {engine!r}")
    run_shards(job, todo, events)
