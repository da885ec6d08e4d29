"""Planning a `datagen render`: resolve the defaults, check every argument, the scene config, the
sensor names and the output directory, and fix the dataset's identity and this run's shards.

Sharding: with N samples and shard size K there are ceil(N / K) shards; shard j holds samples
[j*K, min((j+1)*K, N)). `--shard-index I --num-shards M` takes the shards j with j % M == I (a Slurm
array writes disjoint shards into one DIR). `plan` writes nothing, so a bad command leaves no trace.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from datagen import device, manifest, schema, seeding
from datagen.deadline import Deadline
from datagen.engine import SHARDS_DIR, RunJob
from datagen.errors import DatagenError
from datagen.manifest import ManifestError
from datagen.out_dir import check_writable, foreign_content
from datagen.sample import SampleSpec
from datagen.writer import shard_name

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
    device: str | None = None  # "auto", "cpu", "cuda"; None (not given): the dataset's recorded one, else auto
    layout: str = "shared"  # local engine: "shared" or "render-process" (datagen.device.LAYOUTS)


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
    device: str = "cpu"  # where this run renders (datagen.device): recorded in the manifest, not the identity
    device_note: str = ""  # why (auto's choice, the manifest's record)
    layout: str = "shared"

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
                      max_worker_rss_mb=float(d.get("max_worker_rss_mb", 4096)), ray_address=self.req.ray_address,
                      device=self.device, variant=device.variant_of(self.device), layout=self.layout)


def _canonical(x):
    return json.loads(json.dumps(x, sort_keys=True))


RECORDED_KEYS = ("scene_defaults", "sensors")  # what a dataset keeps from its manifest when the files changed


def _recorded_definition(old: dict, new: dict):
    """When an existing dataset differs from this run's only in its scene defaults and/or its sensors'
    parameters (the same sensors, in the same order), a function that makes the run's SampleSpec render it
    from what it recorded: the dataset goes on as it was defined, whatever the scene YAML or preset files
    say today (keys added since, e.g. a ToF's phase or ambient light, are absent there and each such
    key's absence is the behaviour before it: sensors.params.added_field, scenes.config.resolve_config).
    None otherwise (a real difference: the caller reports it)."""
    if old == new or {k for k in set(old) | set(new) if old.get(k) != new.get(k)} - set(RECORDED_KEYS):
        return None
    if [s.get("name") for s in old.get("sensors", [])] != [s.get("name") for s in new.get("sensors", [])]:
        return None

    def adopt(spec: SampleSpec) -> SampleSpec:
        return dataclasses.replace(
            spec, scene_defaults=old["scene_defaults"] if old["scene_defaults"] != new["scene_defaults"] else None,
            sensor_dicts=tuple(old["sensors"]) if old["sensors"] != new["sensors"] else ())

    return adopt


def _settle_device(req: RenderRequest, existing: dict | None, out: Path) -> tuple[str, str]:
    """(device, note): the dataset's recorded device when --device is not given (one that cannot run here
    refuses in one line), else the requested one (`datagen.device.resolve`; "cuda" without one refuses)."""
    recorded = manifest.recorded_device(existing) if existing is not None and not req.overwrite else None
    if req.device is None and recorded is not None:
        if recorded == "cuda" and (problem := device.cuda_problem()):
            raise DatagenError(f"--out {out}: this dataset renders on cuda (settled in its manifest), but {problem}; "
                               "continue it on a machine with a GPU, or pass --device cpu to go on on the CPU (the "
                               "manifest records which device wrote each shard)")
        return recorded, "settled in the dataset's manifest"
    try:
        dev, note = device.resolve(req.device or "auto")
    except ValueError as e:
        raise DatagenError(str(e)) from None
    if recorded is not None and dev != recorded:
        note += f"; the dataset was settled on {recorded}, this run's shards record {dev}"
    return dev, note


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
    for name, v in (("--workers", req.workers), ("--threads", req.threads)):
        if v is not None:
            _positive(name, v)
    if req.layout not in device.LAYOUTS:
        raise DatagenError(f"--layout must be one of {', '.join(device.LAYOUTS)}, got {req.layout!r}")
    if req.layout == "render-process" and req.engine != "local":
        raise DatagenError("--layout render-process is a layout of --engine local; Ray render tasks share a GPU "
                           "through their num_gpus instead")
    if req.device is not None and req.device not in device.DEVICES:
        raise DatagenError(f"--device must be one of {', '.join(device.DEVICES)}, got {req.device!r}")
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
    check_writable(out)
    try:
        existing = manifest.read(out)
    except ManifestError as e:
        if not req.overwrite:
            raise DatagenError(f"{e}; pass --overwrite to replace the dataset (this deletes its shards), "
                               "or choose another --out") from None
        existing = None
    # A directory holding only datagen artefacts but no manifest yet is a dataset being created by a
    # concurrent run (e.g. another Slurm array task); anything else is somebody's data: never touch it.
    if existing is None and out.is_dir() and foreign_content(out):
        raise DatagenError(f"--out {out}: directory holds files that are not a datagen dataset; "
                           "choose an empty or new directory")
    if existing is not None and not req.overwrite:
        old_version = existing["dataset"].get("schema_version")
        if old_version != schema.SCHEMA_VERSION:
            raise DatagenError(f"--out {out}: holds a schema-{old_version} dataset; this datagen writes schema "
                               f"{schema.SCHEMA_VERSION} (the version is part of the dataset's identity), so it "
                               "cannot add to it: re-render the dataset into a new --out (the trainer, datagen "
                               "validate and datagen export still read the old one), or --overwrite to replace it")
        recorded = _recorded_definition(existing["dataset"], dataset)
        if recorded is not None:
            spec, dataset = recorded(spec), existing["dataset"]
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
    dev, note = _settle_device(req, existing, out)
    # the render process takes the Dr.Jit threads; its CPU workers run numpy
    workers = req.workers if req.workers is not None else device.default_workers(dev, req.layout, cores)
    threads = req.threads if req.threads is not None else (
        cores if req.layout == "render-process" else max(1, cores // workers))
    return Plan(req, spec, out, dataset, n, total, shard_size, rgs, mine, workers, threads, defaults, existing,
                device=dev, device_note=note, layout=req.layout)
