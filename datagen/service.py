"""`datagen render`: plan a sharded dataset, check everything, then render the missing shards.

Sharding: with N samples and shard size K there are ceil(N / K) shards; shard j holds samples
[j*K, min((j+1)*K, N)). `--shard-index I --num-shards M` takes the shards j with j % M == I (a Slurm
array writes disjoint shards into one DIR). Every check (arguments, scene config, sensor names,
output directory, an existing dataset in DIR) runs before anything is written, so a bad command
leaves no trace.
"""

from __future__ import annotations

import fnmatch
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from datagen import manifest, schema
from datagen.manifest import ManifestError
from datagen.sample import SampleError, SampleSpec
from datagen.writer import ShardInfo, ShardLock, ShardWriter, remove_temporaries, sha256_file, shard_name

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULTS_PATH = REPO_ROOT / "configs" / "datagen.yaml"
SHARDS_DIR = "shards"


class DatagenError(Exception):
    """A one-line user error (bad argument, bad config, occupied output directory)."""


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def load_defaults(path: str | os.PathLike = DEFAULTS_PATH) -> dict:
    try:
        d = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise DatagenError(f"{path}: cannot read datagen defaults ({e})") from None
    if not isinstance(d, dict):
        raise DatagenError(f"{path}: datagen defaults must be a mapping")
    return d


def default_sensors(scene: str, defaults: dict) -> list[str]:
    """The documented default sensor set of `scene` (configs/datagen.yaml `default_sensors`)."""
    for entry in defaults.get("default_sensors", []):
        if fnmatch.fnmatchcase(scene, entry["match"]):
            return list(entry["sensors"])
    raise DatagenError(f"no default sensor set matches scene {scene!r}; pass --sensors")


def load_scene_config(path: str | os.PathLike | None) -> dict:
    if path is None:
        return {}
    p = Path(path)
    try:
        d = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise DatagenError(f"--config {p}: no such file") from None
    except (OSError, yaml.YAMLError) as e:
        raise DatagenError(f"--config {p}: cannot read YAML ({e})") from None
    if d is None:
        return {}
    if not isinstance(d, dict):
        raise DatagenError(f"--config {p}: must be a mapping of scene-config keys, got {type(d).__name__}")
    return d


@dataclass
class RenderRequest:
    scene: str
    n: int
    out: str
    config: dict = field(default_factory=dict)
    config_path: str | None = None
    sensors: list[str] | None = None
    seed: int | None = None
    workers: int | None = None
    threads: int | None = None
    shard_size: int | None = None
    row_group_size: int | None = None
    spp: int | None = None
    denoise: bool | None = None
    resume: bool = False
    overwrite: bool = False
    shard_index: int = 0
    num_shards: int = 1
    engine: str = "local"
    ray_address: str | None = None
    progress: bool | None = None  # None: only on a terminal
    argv: list[str] = field(default_factory=list)


@dataclass
class Plan:
    """A checked render request: resolved defaults, the dataset identity and this run's shards."""

    req: RenderRequest
    spec: SampleSpec
    out: Path
    dataset: dict  # identity recorded in (and compared with) the manifest
    n: int
    total_shards: int
    shard_size: int
    row_group_size: int
    mine: list[int]  # shard ids of this slice (j % num_shards == shard_index)
    workers: int
    threads: int
    defaults: dict

    def shard_range(self, j: int) -> tuple[int, int]:
        """Samples [start, stop) of shard j."""
        return j * self.shard_size, min((j + 1) * self.shard_size, self.n)

    @property
    def shards_dir(self) -> Path:
        return self.out / SHARDS_DIR


def _canonical(x):
    return json.loads(json.dumps(x, sort_keys=True))


def _check_writable(out: Path) -> None:
    p = out
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    if p.exists() and not p.is_dir():
        raise DatagenError(f"--out {out}: {p} is not a directory")
    if not os.access(p, os.W_OK | os.X_OK):
        raise DatagenError(f"--out {out}: directory {p} is not writable")


def _positive(name: str, v: int) -> int:
    if v is None or int(v) < 1:
        raise DatagenError(f"{name} must be >= 1, got {v}")
    return int(v)


def plan(req: RenderRequest) -> Plan:
    """Resolve defaults and check everything; writes nothing. Raises DatagenError."""
    import scenes
    import sensors as sensors_pkg

    defaults = load_defaults()
    n = _positive("--n", req.n)
    shard_size = _positive("--shard-size", req.shard_size if req.shard_size is not None else defaults["shard_size"])
    rgs = _positive("--row-group-size",
                    req.row_group_size if req.row_group_size is not None else defaults["row_group_size"])
    spp = _positive("--spp", req.spp if req.spp is not None else defaults["spp"])
    denoise = bool(defaults["denoise"] if req.denoise is None else req.denoise)
    seed = int(defaults.get("seed", 0) if req.seed is None else req.seed)
    if seed < 0:
        raise DatagenError(f"--seed must be >= 0, got {seed}")
    cores = available_cores()
    workers = _positive("--workers", req.workers if req.workers is not None else cores)
    threads = _positive("--threads", req.threads if req.threads is not None else max(1, cores // workers))
    m = _positive("--num-shards", req.num_shards)
    if not 0 <= int(req.shard_index) < m:
        raise DatagenError(f"--shard-index must be in [0, {m}), got {req.shard_index}")
    if req.engine not in ("local", "ray"):
        raise DatagenError(f"--engine must be 'local' or 'ray', got {req.engine!r}")
    if req.resume and req.overwrite:
        raise DatagenError("--resume and --overwrite exclude each other")

    names = scenes.names()
    if req.scene not in names:
        raise DatagenError(f"unknown scene {req.scene!r}; valid scenes: {', '.join(sorted(names))}")
    where = f"--config {req.config_path}" if req.config_path else "scene config"
    try:
        scenes.generate(req.scene, seed=0, **req.config)  # validates keys and types (cheap: numpy only)
    except ValueError as e:
        raise DatagenError(f"{where}: {e}") from None
    sensor_names = list(req.sensors) if req.sensors else default_sensors(req.scene, defaults)
    if len(set(sensor_names)) != len(sensor_names):
        raise DatagenError(f"--sensors lists a sensor twice: {','.join(sensor_names)}")
    sensor_params = []  # a list: the column order is part of the dataset
    for name in sensor_names:
        try:
            sensor_params.append({"name": name, **sensors_pkg.get(name).to_dict()})
        except ValueError as e:
            raise DatagenError(f"--sensors: {e}") from None

    spec = SampleSpec(scene=req.scene, seed=seed, config=_canonical(req.config), sensors=tuple(sensor_names),
                      spp=spp, denoise=denoise)
    dataset = _canonical({
        "scene": req.scene,
        "seed": seed,
        "n": n,
        "shard_size": shard_size,
        "config": req.config,
        "scene_defaults": scenes.load_config(req.scene),
        "sensors": sensor_params,
        "spp": spp,
        "denoise": denoise,
        "schema_version": schema.SCHEMA_VERSION,
    })
    total = math.ceil(n / shard_size)
    mine = [j for j in range(total) if j % m == int(req.shard_index)]

    out = Path(req.out)
    _check_writable(out)
    try:
        existing = manifest.read(out)
    except ManifestError as e:
        if not req.overwrite:
            raise DatagenError(f"{e}; pass --overwrite to replace it") from None
        existing = None
    # A directory holding only datagen artefacts but no manifest yet is a dataset being created by a
    # concurrent run (e.g. another Slurm array task); anything else is somebody's data: never touch it.
    if existing is None and out.is_dir() and _foreign_content(out):
        raise DatagenError(f"--out {out}: directory holds files that are not a datagen dataset; "
                           "choose an empty or new directory")
    if existing is not None and not req.overwrite:
        if existing["dataset"] != dataset:
            diff = manifest.describe_dataset_difference(existing["dataset"], dataset)
            raise DatagenError(f"--out {out}: holds another dataset (differs in {diff}); "
                               "use another --out or --overwrite to replace it")
        if not req.resume:
            have = [shard_name(j) for j in mine
                    if shard_name(j) in existing["shards"] or (out / SHARDS_DIR / shard_name(j)).exists()]
            if have:
                raise DatagenError(f"--out {out}: already holds {len(have)} shard(s) of this dataset "
                                   f"(e.g. {have[0]}); pass --resume to keep them or --overwrite to start over")
    return Plan(req, spec, out, dataset, n, total, shard_size, rgs, mine, workers, threads, defaults)


def _foreign_content(out: Path) -> bool:
    """True when `out` holds anything besides (a previous attempt at) a datagen dataset."""
    allowed = {SHARDS_DIR, manifest.MANIFEST_NAME, manifest.MANIFEST_NAME + ".lock", "preview.png"}
    for p in out.iterdir():
        if p.name not in allowed and not p.name.startswith(manifest.MANIFEST_NAME + ".tmp-"):
            return True
    return False


def shard_is_valid(shards_dir: Path, entry: dict | None) -> bool:
    """A recorded shard is kept on --resume iff its file exists with the recorded size and SHA-256
    (which pins the row count recorded next to it)."""
    if not entry:
        return False
    p = shards_dir / entry["name"]
    try:
        if p.stat().st_size != entry["bytes"]:
            return False
    except FileNotFoundError:
        return False
    return sha256_file(p) == entry["sha256"]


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
    workers_recycled: int = 0
    complete: bool = False
    engine: str = "local"
    workers: int = 1
    threads: int = 1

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
            f"{self.threads} threads)",
            f"  failures  {self.retries} retried samples, {self.crashes} crashed workers, "
            f"{self.workers_recycled} workers recycled",
            f"  dataset   {'complete' if self.complete else 'incomplete'} "
            f"(manifest {self.out / manifest.MANIFEST_NAME})",
        ]
        return "\n".join(lines)


def _prepare_dir(p: Plan) -> None:
    p.shards_dir.mkdir(parents=True, exist_ok=True)
    run = manifest.run_record(p.req.argv or manifest.argv_now(), p.req.engine, p.workers)
    if p.req.overwrite:
        # The new manifest (no shards) replaces the old one in one rename, so from this instant the
        # directory claims nothing about the old shards; they are deleted afterwards.
        manifest.start_run(p.out, p.dataset, p.total_shards, run, replace=True)
        for f in p.shards_dir.iterdir():
            if f.name.startswith("part-") and not f.name.endswith(".lock"):
                f.unlink()
            elif f.is_dir():
                shutil.rmtree(f)
    else:
        try:
            manifest.start_run(p.out, p.dataset, p.total_shards, run)
        except ManifestError as e:  # another run created a different dataset since plan()
            raise DatagenError(str(e)) from None


def _claim(p: Plan, summary: Summary, hold: bool) -> tuple[list[int], dict[int, ShardLock]]:
    """Decide which of my shards to (re)do; with hold=True keep their locks (local engine)."""
    m = manifest.read(p.out) or {"shards": {}}
    todo, locks = [], {}
    for j in p.mine:
        name = shard_name(j)
        entry = m["shards"].get(name)
        lock = ShardLock(p.shards_dir / name)
        if p.req.resume and shard_is_valid(p.shards_dir, entry):
            summary.shards_kept += 1
            summary.samples_kept += entry["rows"]
            if lock.acquire():  # tidy the lock file a killed writer left after publishing the shard
                lock.release()
            continue
        if not lock.acquire():
            summary.shards_busy.append(name)
            continue
        remove_temporaries(p.shards_dir / name)
        if entry is not None or (p.shards_dir / name).exists():
            manifest.forget_shard(p.out, name)
            (p.shards_dir / name).unlink(missing_ok=True)
        todo.append(j)
        if hold:
            locks[j] = lock
        else:
            lock.release()
    return todo, locks


def _progress(p: Plan, total: int):
    from tqdm import tqdm

    disable = (not sys.stderr.isatty()) if p.req.progress is None else not p.req.progress
    return tqdm(total=total, unit="frame", desc=f"render {p.spec.scene}", disable=disable, smoothing=0.1,
                dynamic_ncols=True)


def _run_local(p: Plan, todo: list[int], locks: dict[int, ShardLock], summary: Summary, bar) -> None:
    from datagen.engine_local import render_samples

    indices = [i for j in todo for i in range(*p.shard_range(j))]
    stats: dict = {}
    shard_iter = iter(todo)
    writer: ShardWriter | None = None
    j = -1
    rows = render_samples(p.spec, indices, workers=p.workers, threads=p.threads,
                          max_samples=int(p.defaults.get("max_samples_per_worker", 500)),
                          max_rss_mb=float(p.defaults.get("max_worker_rss_mb", 4096)), stats=stats)
    try:
        for row in rows:
            if writer is None:
                j = next(shard_iter)
                start, stop = p.shard_range(j)
                writer = ShardWriter(p.shards_dir / shard_name(j), p.spec.sensor_models(), start, stop,
                                     p.row_group_size)
            writer.add(row)
            summary.samples_rendered += 1
            bar.update(1)
            if writer.is_full:
                info = writer.commit()
                writer = None
                _record(p, info, summary)
                locks.pop(j).release()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        rows.close()  # stops the worker processes now, not at garbage collection
        summary.retries += stats.get("retries", 0)
        summary.crashes += stats.get("crashes", 0)
        summary.workers_recycled += stats.get("workers_recycled", 0)
        for lock in locks.values():
            lock.release()


def _record(p: Plan, info: ShardInfo, summary: Summary) -> None:
    m = manifest.record_shard(p.out, info)
    summary.shards_written += 1
    summary.bytes_written += info.bytes
    summary.complete = bool(m.get("complete"))


def render(req: RenderRequest, out_stream=None) -> Summary:
    """Plan, check and run a `datagen render`; prints a one-screen summary. Raises DatagenError or
    SampleError (the run stops at the first sample that fails twice; finished shards are kept)."""
    p = plan(req)
    t0 = time.perf_counter()
    summary = Summary(out=p.out, engine=req.engine, workers=p.workers, threads=p.threads)
    _prepare_dir(p)
    todo, locks = _claim(p, summary, hold=(req.engine == "local"))
    n_todo = sum(p.shard_range(j)[1] - p.shard_range(j)[0] for j in todo)
    bar = _progress(p, n_todo)
    try:
        if todo and req.engine == "local":
            _run_local(p, todo, locks, summary, bar)
        elif todo:
            from datagen.engine_ray import run_ray

            run_ray(p, todo, summary, bar, on_shard=lambda info: _record(p, info, summary))
    finally:
        bar.close()
        for lock in locks.values():
            lock.release()
        summary.seconds = time.perf_counter() - t0
        m = manifest.read(p.out)
        summary.complete = bool(m and m.get("complete"))
    print(summary.text(), file=out_stream or sys.stdout)
    return summary


__all__ = ["DatagenError", "RenderRequest", "SampleError", "Summary", "plan", "render", "default_sensors"]
