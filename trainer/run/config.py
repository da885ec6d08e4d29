"""Typed training configuration (`configs/train/*.yaml`) with errors that name the offending key.

A config is a tree of dataclasses; `load_config(path)` reads YAML, rejects unknown keys (with a
"did you mean" hint) and values of the wrong type, and checks cross-field rules (crop sizes that
are multiples of the ViT patch, batch divisible by accumulation x world size, ...). Every error
is a `ConfigError` (a ValueError) whose message starts with "<file>: <dotted.key>: ".

Defaults follow the Any2Full paper (§3.3 "Implementation Details" and Supp. "Loss Definition"):
Adam, lr 5e-5 for the SAPE, 10 K warm-up steps then cosine decay, 224 K steps, batch 16, the four
losses (SSI, gradient matching, sparse anchor, relative-structure SSIM) each weighted 0.5.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from scenes.config_check import check_type

PATCH = 14  # ViT patch size of DINOv2 / Depth Anything v2: crops must be multiples of it


class ConfigError(ValueError):
    """A bad training config: message names the file and the dotted key."""


@dataclass
class ModelConfig:
    encoder: Literal["vitt", "vits", "vitb", "vitl"] = "vits"
    mode: Literal["reference", "fixed"] = "reference"
    input_size: int = 518  # short side the model resizes to (its own resize rule, trainer.model.preprocess)
    min_depth: float = 1e-6  # metres; clamp of the metric output (official CLI default)
    max_depth: float = 1e3  # metres
    backbone_weights: str | None = None  # official DA-v2 .pth; None = random init (tests only)
    init_weights: str | None = None  # optional Any2Full checkpoint to start from
    # train DA-v2 (encoder + DPT head) too, not only the SAPE: for an encoder with no pretrained weights (the
    # tiny CPU recipe: a frozen random backbone freezes noise). The paper freezes it (false).
    train_backbone: bool = False


@dataclass
class SourceConfig:
    """One training/validation data source."""

    path: str
    # "shards", "hypersim" or a dataset reader of trainer.data.readers (README "Bring your own data",
    # docs/benchmarks.md); a source may also be written "KIND:PATH" (a string or the path of a mapping)
    kind: Literal["shards", "hypersim", "kitti_dc", "nyu", "ibims", "void", "diode", "eth3d", "vkitti2", "tartanair",
                  "folder", "rosbag"] = "shards"
    name: str = ""  # label in logs; defaults to the folder name
    weight: float = 1.0  # relative sampling weight in the mixed stream
    raw_input: str | None = None  # overrides data.raw_input for this source
    hypersim_split_csv: str | None = None  # Hypersim split CSV; default: looked up in the tree
    optional: bool = False  # a missing path is skipped (with a note) instead of an error


@dataclass
class AugmentConfig:
    hflip: bool = True
    scale_min: float = 1.0  # random up-scaling before the crop (1 = crop at native resolution)
    scale_max: float = 1.25
    color_jitter: float = 0.2  # strength of brightness / contrast / saturation jitter, 0 = off
    hue_jitter: float = 0.02  # fraction of a full hue turn


@dataclass
class DataConfig:
    sources: list[SourceConfig] = field(default_factory=list)
    # a folder whose datasets (datagen output, a Hypersim tree) become the sources, each weighted as
    # the `sources` entry of the same name if there is one (else 1); resolved when the config loads
    discover: str | None = None
    crop: list[int] = field(default_factory=lambda: [476, 630])  # training crop [H, W], multiples of 14
    # a weighted mixture of baked columns and patterns (trainer.data.raw_input), e.g.
    # "0.5*column(raw_tof_ds77c) + 0.25*random(100~2000) + 0.25*hole"; "paper" = the paper's recipe
    raw_input: str = "paper"
    val_fraction: float = 0.05  # shard samples held out for validation, chosen by hash of sample_id
    shuffle_buffer: int = 256  # rows shuffled together (spans several row groups / shards)
    num_workers: int = 2
    augment: AugmentConfig = field(default_factory=AugmentConfig)


@dataclass
class OptimConfig:
    lr: float = 5e-5
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    weight_decay: float = 0.0
    steps: int = 224_000
    warmup_steps: int = 10_000
    schedule: Literal["cosine", "constant"] = "cosine"
    min_lr_ratio: float = 0.0  # cosine floor as a fraction of lr
    batch_size: int = 16  # GLOBAL batch per optimizer step (all ranks x accumulation)
    grad_accum: int = 1
    clip_grad_norm: float = 1.0  # 0 = no clipping
    backbone_lr_mult: float = 1.0  # lr of DA-v2's parameters as a multiple of lr (model.train_backbone only)


@dataclass
class LossConfig:
    ssi: float = 0.5
    gm: float = 0.5
    anchor: float = 0.5
    rssim: float = 0.5


@dataclass
class CheckpointConfig:
    every: int = 5000  # steps
    keep_last: int = 3


@dataclass
class LogConfig:
    every: int = 50  # steps between JSONL/TensorBoard scalar records
    image_every: int = 2000  # steps between image panels, 0 = never
    tensorboard: bool = True
    progress: bool = True


@dataclass
class ValConfig:
    every: int = 5000  # steps; 0 = only at the end
    max_samples: int = 64
    patterns: list[str] = field(default_factory=lambda: ["paper"])


@dataclass
class TrainConfig:
    out_dir: str = "runs/any2full"
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    amp: Literal["bf16", "none"] = "bf16"  # bf16 autocast is used on CUDA only (and on the CPU with amp_cpu)
    amp_cpu: bool = False  # also autocast bf16 on the CPU: the CUDA recipe's numerics where no GPU is (tests)
    # torch.compile the training forward; off by default (unmeasured on a GPU: turn on where a run shows a
    # gain). --resume is bit-identical only with compile off and deterministic: true
    compile: bool = False
    deterministic: bool = False
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    log: LogConfig = field(default_factory=LogConfig)
    val: ValConfig = field(default_factory=ValConfig)
    source_file: str = field(default="", metadata={"internal": True})
    skipped_sources: list[str] = field(default_factory=list, metadata={"internal": True})  # notes, one a source


def _convert(value: Any, tp: Any, key: str, where: str) -> Any:
    """Check `value` against the annotation `tp` (the shared checker `scenes.config_check`; nested
    sections are built recursively) and return it."""
    return check_type(value, tp, key, where, ConfigError, nested=lambda v, cls, k: _build(cls, v, k, where))


def _build(cls: type, raw: dict, prefix: str, where: str):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    kwargs = {}
    for k, v in raw.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in fields:
            close = difflib.get_close_matches(str(k), list(fields), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (valid keys: {', '.join(fields)})"
            raise ConfigError(f"{where}: unknown key '{key}'{hint}")
        kwargs[k] = _convert(v, hints[k], key, where)
    missing = [
        n for n, f in fields.items()
        if n not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        key = f"{prefix}.{missing[0]}" if prefix else missing[0]
        raise ConfigError(f"{where}: {key}: required key is missing")
    return cls(**kwargs)


def _check(cfg: TrainConfig, where: str) -> None:
    def err(key: str, msg: str):
        raise ConfigError(f"{where}: {key}: {msg}")

    if len(cfg.data.crop) != 2 or any(c <= 0 or c % PATCH for c in cfg.data.crop):
        err("data.crop", f"expected [H, W], positive multiples of {PATCH}, got {cfg.data.crop}")
    if not cfg.data.sources and not cfg.data.discover:
        err("data.sources", "at least one source is required (or data.discover: a folder of datasets)")
    for i, s in enumerate(cfg.data.sources):
        if not s.weight > 0:
            err(f"data.sources[{i}].weight", f"must be > 0, got {s.weight}")
    if not 0.0 <= cfg.data.val_fraction < 1.0:
        err("data.val_fraction", f"must be in [0, 1), got {cfg.data.val_fraction}")
    if cfg.data.shuffle_buffer < 1:
        err("data.shuffle_buffer", "must be >= 1")
    if cfg.data.num_workers < 0:
        err("data.num_workers", "must be >= 0")
    a = cfg.data.augment
    if not 0 < a.scale_min <= a.scale_max:
        err("data.augment.scale_min", f"need 0 < scale_min <= scale_max, got {a.scale_min}, {a.scale_max}")
    if cfg.model.input_size <= 0 or cfg.model.input_size % PATCH:
        err("model.input_size", f"must be a positive multiple of {PATCH}, got {cfg.model.input_size}")
    if not 0 < cfg.model.min_depth < cfg.model.max_depth:
        err("model.min_depth", "need 0 < min_depth < max_depth")
    o = cfg.optim
    if not o.lr > 0:
        err("optim.lr", f"must be > 0, got {o.lr}")
    if len(o.betas) != 2 or not all(0 <= b < 1 for b in o.betas):
        err("optim.betas", f"expected two values in [0, 1), got {o.betas}")
    if o.steps < 1:
        err("optim.steps", "must be >= 1")
    if not 0 <= o.warmup_steps < o.steps:
        err("optim.warmup_steps", f"must be in [0, steps={o.steps}), got {o.warmup_steps}")
    if o.grad_accum < 1:
        err("optim.grad_accum", "must be >= 1")
    if o.batch_size < 1 or o.batch_size % o.grad_accum:
        err("optim.batch_size", f"must be a positive multiple of grad_accum={o.grad_accum}, got {o.batch_size}")
    if o.clip_grad_norm < 0:
        err("optim.clip_grad_norm", "must be >= 0")
    if not o.backbone_lr_mult > 0:
        err("optim.backbone_lr_mult", f"must be > 0, got {o.backbone_lr_mult}")
    if o.backbone_lr_mult != 1.0 and not cfg.model.train_backbone:
        err("optim.backbone_lr_mult", "applies only with model.train_backbone: true (the backbone is frozen)")
    if cfg.checkpoint.every < 1:
        err("checkpoint.every", "must be >= 1")
    if cfg.checkpoint.keep_last < 1:
        err("checkpoint.keep_last", "must be >= 1")
    if cfg.log.every < 1:
        err("log.every", "must be >= 1")
    if cfg.val.max_samples < 0:
        err("val.max_samples", "must be >= 0")
    from trainer.run.guard import config_range_problems

    for key, problem in config_range_problems(cfg):  # finite values and the ranges of rates and weights
        err(key, problem)


def config_from_dict(raw: dict, where: str = "<config>", base_dir: Path | None = None) -> TrainConfig:
    """Build and validate a TrainConfig. Relative data/weight paths resolve against `base_dir`
    (the repository root for files under configs/train/, see `load_config`)."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: top level must be a mapping, got {type(raw).__name__}")
    raw = _expand_sources(raw, where)
    cfg = _build(TrainConfig, raw, "", where)
    _check(cfg, where)
    cfg.source_file = where

    def res(p: str | None) -> str | None:
        if p is None or base_dir is None or Path(p).is_absolute():
            return p
        return str(base_dir / p)

    for s in cfg.data.sources:
        s.path = res(s.path)
        s.hypersim_split_csv = res(s.hypersim_split_csv)
    cfg.model.backbone_weights = res(cfg.model.backbone_weights)
    cfg.model.init_weights = res(cfg.model.init_weights)
    cfg.out_dir = res(cfg.out_dir)
    for s in cfg.data.sources:
        if not s.name:
            s.name = _source_name(s)
    if cfg.data.discover:
        _discover_sources(cfg, res(cfg.data.discover), where)
    from trainer.data.readers import address_path

    kept = [s for s in cfg.data.sources if not (s.optional and not Path(address_path(s.path)).exists())]
    cfg.skipped_sources += [f"optional source {s.name!r} not found ({s.path}): training without it"
                            for s in cfg.data.sources if s not in kept]
    cfg.data.sources = kept
    if not kept:
        raise ConfigError(f"{where}: data.sources: none of the optional sources exists")
    return cfg


def _source_name(s: SourceConfig) -> str:
    """A dataset's name: its folder, or the folder above a shards/ folder (datagen's data/<scene>/shards)."""
    from trainer.data.readers import address_path

    p = Path(address_path(s.path))  # a rosbag: address carries its topics after '?'
    return (p.parent.name if p.name == "shards" and p.parent.name else p.name) or s.path


def _discover_sources(cfg: TrainConfig, folder: str, where: str) -> None:
    """Replace data.sources by the datasets under `folder` (weights by name from the listed sources)."""
    from trainer.data.discover import find_datasets

    found, skipped = find_datasets(folder)
    cfg.skipped_sources.extend(skipped)
    if not found:
        left_out = "".join(f"\n    ({note})" for note in skipped)
        raise ConfigError(
            f"{where}: data.discover: no datasets under {folder}/ (looked for <name>/shards/part-*.parquet written "
            f"by datagen, and Hypersim trees){left_out}; make one first, e.g.\n"
            "    datagen render --scene warehouse_black --n 5000      # writes data/warehouse_black\n"
            "then run trainer fit again")
    template = {s.name: s for s in cfg.data.sources}
    sources = []
    for name, kind, path in found:
        t = template.get(name)
        sources.append(SourceConfig(path=str(path), kind=kind, name=name, weight=t.weight if t else 1.0,
                                    raw_input=t.raw_input if t else None))
    cfg.data.sources = sources
    cfg.data.discover = None  # resolved: the saved config lists exactly what was trained on


def _expand_sources(raw: dict, where: str) -> dict:
    """`data.sources` entries written "KIND:PATH" (a string, or the `path` of a mapping without `kind`)
    become {path, kind} mappings."""
    from trainer.data.errors import DataError
    from trainer.data.readers import split_source

    data = raw.get("data")
    if not isinstance(data, dict) or not isinstance(data.get("sources"), list):
        return raw
    out = []
    for i, s in enumerate(data["sources"]):
        try:
            if isinstance(s, str):
                kind, path = split_source(s)
                s = {"path": path, "kind": kind or "shards"}
            elif isinstance(s, dict) and isinstance(s.get("path"), str) and "kind" not in s:
                kind, path = split_source(s["path"])
                if kind is not None:
                    s = {**s, "path": path, "kind": kind}
        except DataError as e:
            raise ConfigError(f"{where}: data.sources[{i}]: {e}") from None
        out.append(s)
    return {**raw, "data": {**data, "sources": out}}


def load_config(path: str | Path, overrides: dict | None = None) -> TrainConfig:
    """Read a YAML training config. Relative paths in it are relative to the current directory
    (configs are run from the repository root, like the README's commands) and are stored absolute,
    so a checkpoint's recorded config is usable from anywhere.

    `overrides` is a nested dict merged on top (used by tests and the CLI's --set)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if overrides:
        raw = merge(raw, overrides)
    return config_from_dict(raw, str(path), base_dir=Path.cwd())


def merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def parse_set(items: list[str]) -> dict:
    """`--set optim.lr=1e-4 --set data.num_workers=0` -> nested dict (values parsed as YAML)."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        key, val = item.split("=", 1)
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = yaml.safe_load(val)
    return out


def to_dict(cfg: TrainConfig) -> dict:
    d = dataclasses.asdict(cfg)
    d.pop("source_file", None)
    d.pop("skipped_sources", None)
    return d
