"""`datagen render`: plan a sharded dataset, check everything, then render the missing shards.

Sharding: with N samples and shard size K there are ceil(N / K) shards; shard j holds samples
[j*K, min((j+1)*K, N)). `--shard-index I --num-shards M` takes the shards j with j % M == I (a Slurm
array writes disjoint shards into one DIR). Every check (arguments, scene config, sensor names,
output directory, an existing dataset in DIR) runs before anything is written, so a bad command
leaves no trace.
"""

from __future__ import annotations

import errno
import fnmatch
import json
import math
import os
import resource
import shutil
import stat
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from datagen import engines, manifest, schema, seeding
from datagen.deadline import Deadline
from datagen.engine import SHARDS_DIR, RunEvents, RunJob, shard_is_valid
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
from datagen.sample import SampleError, SampleSpec
from datagen.worker_pool import warm_rate
from datagen.writer import ShardInfo, ShardLock, shard_name

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULTS_PATH = REPO_ROOT / "configs" / "datagen.yaml"


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _yaml_reason(e: Exception) -> str:
    """One line for a YAML error (PyYAML's own message spans several lines with a source excerpt)."""
    mark = getattr(e, "problem_mark", None)
    problem = getattr(e, "problem", None) or str(e).splitlines()[0]
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{problem}{where}"


def load_defaults(path: str | os.PathLike = DEFAULTS_PATH) -> dict:
    try:
        d = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise DatagenError(f"{path}: cannot read datagen defaults ({_yaml_reason(e)})") from None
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
        raise DatagenError(f"--config {p}: cannot read YAML ({_yaml_reason(e)})") from None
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
    sample_timeout: float | None = None  # per-sample deadline in seconds; None: from measured sample times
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
    existing: dict | None = None  # the manifest found in DIR at planning time

    def shard_range(self, j: int) -> tuple[int, int]:
        """Samples [start, stop) of shard j."""
        return j * self.shard_size, min((j + 1) * self.shard_size, self.n)

    @property
    def shards_dir(self) -> Path:
        return self.out / SHARDS_DIR

    def job(self) -> RunJob:
        d = self.defaults
        deadline = Deadline(fixed=self.req.sample_timeout) if self.req.sample_timeout else Deadline()
        return RunJob(spec=self.spec, out=self.out, dataset=self.dataset, n=self.n, shard_size=self.shard_size,
                      row_group_size=self.row_group_size, workers=self.workers, threads=self.threads,
                      deadline=deadline, max_samples_per_worker=int(d.get("max_samples_per_worker", 500)),
                      max_worker_rss_mb=float(d.get("max_worker_rss_mb", 4096)), ray_address=self.req.ray_address)


def _canonical(x):
    return json.loads(json.dumps(x, sort_keys=True))


def _check_writable(out: Path) -> None:
    """--out, or its nearest existing ancestor, must be a writable folder (symlinks followed; a loop or
    a dangling link is refused here, before anything is written)."""
    p = out
    while True:
        try:
            st = os.stat(p)
        except (FileNotFoundError, NotADirectoryError):  # walk up to the component that exists
            if os.path.islink(p) and os.path.lexists(p) and p.parent.is_dir():
                raise DatagenError(f"--out {out}: {p} is a symbolic link to nothing") from None
            if p.parent == p:
                return
            p = p.parent
            continue
        except OSError as e:
            raise DatagenError(f"--out {out}: {describe_os_error(e, p)}") from None
        if not stat.S_ISDIR(st.st_mode):
            raise DatagenError(f"--out {out}: {p} is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            try:
                ro = bool(os.statvfs(p).f_flag & os.ST_RDONLY)
            except OSError:
                ro = False
            raise DatagenError(f"--out {out}: directory {p} is not writable"
                               + (" (read-only filesystem)" if ro else ""))
        return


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
    if req.overwrite and m > 1:
        raise DatagenError("--overwrite cannot be used with --num-shards > 1 (each slice would delete the others' "
                           "shards); clear the folder once before starting the array, e.g. rm -r "
                           f"{req.out}, and start every slice without --overwrite")
    if req.sample_timeout is not None and not (req.sample_timeout > 0 and math.isfinite(req.sample_timeout)):
        raise DatagenError(f"--sample-timeout must be a positive number of seconds, got {req.sample_timeout}")

    names = scenes.names()
    if req.scene not in names:
        raise DatagenError(f"unknown scene {req.scene!r}; valid scenes: {', '.join(sorted(names))}")
    where = f"--config {req.config_path}" if req.config_path else "scene config"
    try:
        if any(not isinstance(k, str) for k in req.config):
            raise ValueError(f"keys must be strings, got {[k for k in req.config if not isinstance(k, str)][:3]}")
        for reserved in ("seed", "name"):
            if reserved in req.config:
                raise ValueError(f"{reserved!r} is not a scene-config key (the per-sample scene seed comes from "
                                 "--seed and the sample index; the scene name from --scene)")
        scenes.generate(req.scene, seed=0, **req.config)  # validates keys and types (cheap: numpy only)
    except (ValueError, TypeError) as e:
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
        "seeding_version": seeding.SEEDING_VERSION,
    })
    total = math.ceil(n / shard_size)
    mine = [j for j in range(total) if j % m == int(req.shard_index)]

    out = Path(req.out)
    _check_writable(out)
    try:
        existing = manifest.read(out)
    except ManifestError as e:
        if not req.overwrite:
            raise DatagenError(f"{e}; pass --overwrite to replace the dataset (this deletes its shards), "
                               "or choose another --out") from None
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
    return Plan(req, spec, out, dataset, n, total, shard_size, rgs, mine, workers, threads, defaults, existing)


def _foreign_content(out: Path) -> bool:
    """True when `out` holds anything besides (a previous attempt at) a datagen dataset."""
    allowed = {SHARDS_DIR, manifest.MANIFEST_NAME, manifest.MANIFEST_NAME + ".lock", "preview.png"}
    for p in out.iterdir():
        if p.name not in allowed and not p.name.startswith(manifest.MANIFEST_NAME + ".tmp-"):
            return True
    return False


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
    warm_fps: float | None = None  # after every worker's first sample (`worker_pool.warm_rate`); local engine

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


def _raise_nofile_limit(need: int) -> int:
    """Raise the soft open-file limit towards the hard one when `need` descriptors are wanted."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = need + 64
    if soft != resource.RLIM_INFINITY and soft < want:
        new = want if hard == resource.RLIM_INFINITY else min(hard, want)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (new, hard))
            soft = new
        except (ValueError, OSError):
            pass
    return soft


def _overwrite(p: Plan, run: dict) -> None:
    """--overwrite: hold the lock of every shard (present or planned, old dataset or new) at once, so
    no other run is writing any of them, then replace the manifest in one rename and delete the old
    shards. A run of the old dataset that takes a shard later cannot publish it: its identity no
    longer matches the manifest (engine.publish_shard)."""
    names = {shard_name(j) for j in range(p.total_shards)}
    if p.existing is not None:
        names |= {shard_name(j) for j in range(int(p.existing["num_shards"]))}
    for f in p.shards_dir.iterdir():
        if f.name.startswith("part-") and ".parquet" in f.name:
            names.add(f.name[:f.name.index(".parquet") + len(".parquet")])
    limit = _raise_nofile_limit(len(names))
    if limit != resource.RLIM_INFINITY and len(names) + 32 > limit:
        raise DatagenError(f"--overwrite {p.out}: needs to lock {len(names)} shards at once but the open-file "
                           f"limit is {limit}; raise it (ulimit -n {len(names) + 64}) or delete the folder "
                           f"(rm -r {p.out}) and render again")
    held: list[ShardLock] = []
    try:
        for name in sorted(names):
            lock = ShardLock(p.shards_dir / name)
            if not lock.acquire():
                raise DatagenError(f"--overwrite {p.out}: {name} is being written by another run ({lock.holder()}); "
                                   "nothing was deleted; stop that run or wait for it to finish, then retry")
            held.append(lock)
        # The new manifest (no shards) replaces the old one in one rename, so from this instant the
        # directory claims nothing about the old shards; they are deleted afterwards.
        manifest.start_run(p.out, p.dataset, p.total_shards, run, replace=True)
        for f in p.shards_dir.iterdir():
            if f.name.startswith("part-") and not f.name.endswith(".lock"):
                f.unlink()
            elif f.is_dir():
                shutil.rmtree(f)
    finally:
        for lock in held:
            lock.release()


def _warn_versions(p: Plan, run: dict, err) -> None:
    """--resume: say when earlier runs of this dataset recorded other package versions."""
    if p.existing is None:
        return
    now = run["versions"]
    seen: dict[str, set[str]] = {}
    for r in p.existing.get("runs", []):
        for k, v in (r.get("versions") or {}).items():
            if k in now and v != now[k]:
                seen.setdefault(k, set()).add(str(v))
    if seen:
        diff = ", ".join(f"{k} {'/'.join(sorted(v))} (now {now[k]})" for k, v in sorted(seen.items()))
        print(f"datagen render: warning: {p.out} holds shards of earlier runs with other package versions: {diff}; "
              "kept shards may differ in bytes from ones rendered now (use --overwrite for a uniform dataset)",
              file=err)


def _prepare_dir(p: Plan, err) -> None:
    p.shards_dir.mkdir(parents=True, exist_ok=True)
    run = manifest.run_record(p.req.argv or manifest.argv_now(), p.req.engine, p.workers)
    if p.req.overwrite:
        _overwrite(p, run)
        return
    if p.req.resume:
        _warn_versions(p, run, err)
    try:
        manifest.start_run(p.out, p.dataset, p.total_shards, run)
    except ManifestError as e:  # another run created a different dataset since plan()
        raise DatagenError(f"{e}; use another --out") from None


def _select(p: Plan, summary: Summary) -> list[int]:
    """My shards that need (re)doing; a valid recorded shard is kept on --resume. Takes no locks: the
    engine claims each shard when it starts it (engine.claim_shard)."""
    m = manifest.read(p.out) or {"shards": {}}
    todo = []
    for j in p.mine:
        name = shard_name(j)
        entry = m["shards"].get(name)
        if p.req.resume and shard_is_valid(p.shards_dir, entry):
            summary.shards_kept += 1
            summary.samples_kept += entry["rows"]
            lock = ShardLock(p.shards_dir / name)
            if lock.acquire():  # tidy the lock file a killed writer left after publishing the shard
                lock.release()
            continue
        todo.append(j)
    return todo


def _progress(p: Plan, total: int):
    from tqdm import tqdm

    disable = (not sys.stderr.isatty()) if p.req.progress is None else not p.req.progress
    return tqdm(total=total, unit="frame", desc=f"render {p.spec.scene}", disable=disable, smoothing=0.1,
                dynamic_ncols=True)


def _finished_shards(out: Path) -> int:
    try:
        m = manifest.read(out)
    except ManifestError:
        return 0
    return len(m["shards"]) if m else 0


def render(req: RenderRequest, out_stream=None, err_stream=None) -> Summary:
    """Plan, check and run a `datagen render`; prints a one-screen summary.

    Raises DatagenError for every user error and fault, each one line with the path, the cause and
    the command that continues: FaultError (disk full, read-only or vanished folder), StaleRunError
    (the dataset was replaced meanwhile), InterruptedRun (SIGTERM/SIGINT, raised by the CLI's signal
    handler); SampleError when a sample fails all its attempts. Finished shards are always kept."""
    err = err_stream or sys.stderr
    p = plan(req)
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
            _prepare_dir(p, err)
            todo = _select(p, summary)
        except OSError as e:
            raise FaultError(f"{describe_os_error(e)}; nothing of this run was written; fix the cause and run "
                             "the same command again") from None
        n_todo = sum(p.shard_range(j)[1] - p.shard_range(j)[0] for j in todo)
        bar = _progress(p, n_todo)
        if todo:
            engines.run(req.engine, p.job(), todo, events)
    except WriteFailed as e:
        raise fault_from_os_error(e.error, e.path, _finished_shards(p.out), argv) from None
    except InterruptedRun as e:
        raise InterruptedRun(f"{e}; {_finished_shards(p.out)} finished shard(s) in {p.out} are kept; "
                             f"continue with: {resume_command(argv)}", e.signum) from None
    except OSError as e:  # a manifest update or a claim hit the fault
        if e.errno in (errno.EINTR,):
            raise
        raise fault_from_os_error(e, getattr(e, "filename", None) or p.out, _finished_shards(p.out), argv) from None
    finally:
        if bar is not None:
            bar.close()
        summary.seconds = time.perf_counter() - t0
        st = events.stats
        summary.retries += st.get("retries", 0)
        summary.crashes += st.get("crashes", 0)
        summary.timeouts += st.get("timeouts", 0)
        summary.workers_recycled += st.get("workers_recycled", 0)
        summary.warm_fps = warm_rate(st.get("completed_at", []), p.workers)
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
