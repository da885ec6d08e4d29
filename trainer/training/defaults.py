"""What bare `trainer fit` trains: the device's default recipe on the datasets under data/.

- CPU: `configs/train/tiny_cpu.yaml`, a tiny encoder that learns in minutes on two cores;
- CUDA: `configs/train/paper_vits.yaml`, the paper's ViT-S recipe.
Either way `data.discover: data` replaces the recipe's sources by the datasets found under data/
(`trainer.data.discover`), each at the weight the recipe gives a source of that name (else 1).

Unless a `--set` names a raw input, each discovered datagen dataset trains on the sensors that were
rendered into it (`sensor_recipe`): its baked simulated columns, sharing half the weight equally,
mixed with the paper recipe for the other half. A dataset with no simulated column keeps `paper`.
A column recorded from a real sensor (`raw_native`, what `trainer import` writes) is never mixed in:
its rows take their ground truth from that same raw depth, so it would train on input equal to target.
"""

from __future__ import annotations

from pathlib import Path

DATA_DIR = "data"
CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "train"
DEVICE_CONFIGS = {"cpu": "tiny_cpu.yaml", "cuda": "paper_vits.yaml"}
# Seconds per optimizer step of the shipped CPU recipe on 2 idle cores, data loading and validation
# included (docs/cpu_recipe.md: measured CPU time per step, projected); the plan's expected time.
CPU_STEP_S = 1.2
# What that figure was measured for: overriding one of these keys leaves the time unmeasured.
CPU_TIMED_KEYS = ("model.encoder", "model.input_size", "model.train_backbone", "data.crop", "optim.batch_size")
SENSOR_SHARE = 0.5  # of the raw input drawn from the rendered sensors; the rest is the paper recipe
REAL_COLUMNS = frozenset({"raw_native"})


def default_config() -> tuple[Path, str]:
    """(config path, device kind) for this machine."""
    import torch

    device = "cuda" if torch.cuda.is_available() else "cpu"
    return CONFIG_DIR / DEVICE_CONFIGS[device], device


def sensor_recipe(columns) -> str | None:
    """The raw-input mixture for a dataset with these baked columns (module docstring), or None."""
    sim = sorted(c for c in columns if c not in REAL_COLUMNS)
    if not sim:
        return None
    w = SENSOR_SHARE / len(sim)
    return " + ".join([f"{w:.4g}*column({c})" for c in sim] + [f"{1 - SENSOR_SHARE:.4g}*paper"])


def use_rendered_sensors(cfg, overrides: dict) -> None:
    """Give each discovered shard source without a raw input of its own the `sensor_recipe` of its
    columns; nothing when `overrides` (the --set keys) name data.raw_input or data.sources."""
    from trainer.data.discover import baked_columns

    data = overrides.get("data") if isinstance(overrides.get("data"), dict) else {}
    if "raw_input" in data or "sources" in data:
        return
    for s in cfg.data.sources:
        if s.kind == "shards" and s.raw_input is None:
            s.raw_input = sensor_recipe(baked_columns(s.path))


def training_frames(cfg) -> int | None:
    """Rows of the shard sources outside the held-out fraction (None when a source is not shards)."""
    import pyarrow.parquet as pq

    from trainer.data.shards import find_shards

    if any(s.kind != "shards" for s in cfg.data.sources):
        return None
    rows = sum(pq.ParquetFile(f).metadata.num_rows for s in cfg.data.sources for f in find_shards(s.path))
    return round(rows * (1 - cfg.data.val_fraction))


def _get(cfg, dotted: str):
    obj = cfg
    for k in dotted.split("."):
        obj = getattr(obj, k)
    return obj


def describe_plan(path: Path, device: str, cfg) -> str:
    """The plan bare fit prints first: steps, samples, passes over the data, and the expected time of the
    shipped CPU recipe (CPU_STEP_S), or why there is none."""
    import yaml

    from trainer.run.config import config_from_dict

    o = cfg.optim
    frames = training_frames(cfg)
    passes = f", {o.steps * o.batch_size / frames:.1f} passes over {frames} training frames" if frames else ""
    line = f"trainer fit: plan: {o.steps} steps x batch {o.batch_size} = {o.steps * o.batch_size} samples{passes}"
    if device != "cpu":
        return line + "; the progress bar shows the expected time"
    raw = yaml.safe_load(Path(path).read_text())
    raw["data"] = {**raw["data"], "discover": None, "sources": [{"path": DATA_DIR}]}  # the keys, not the data
    shipped = config_from_dict(raw, str(path))
    changed = [k for k in CPU_TIMED_KEYS if _get(cfg, k) != _get(shipped, k)]
    if changed:
        return line + f"; expected time not measured with {', '.join(changed)} changed (the progress bar's ETA)"
    minutes = o.steps * CPU_STEP_S / 60
    return (line + f"; expected ~{minutes:.0f} min on 2 idle cores ({CPU_STEP_S:g} s/step, docs/cpu_recipe.md; "
            "longer on a busy machine: the progress bar's ETA)")


def describe_choice(path: Path, device: str, cfg) -> str:
    """What bare `trainer fit` chose, and how to override it (printed before training)."""
    lines = [f"trainer fit: no --config given: {device.upper()} default {path} "
             f"({cfg.model.encoder}, {cfg.optim.steps} steps, batch {cfg.optim.batch_size})",
             f"trainer fit: datasets found under {DATA_DIR}/:"]
    for s in cfg.data.sources:
        lines.append(f"    {s.name:<20} {s.kind:<9} weight {s.weight:g}  {s.path}")
        lines.append(f"    {'':<20} raw input {s.raw_input or cfg.data.raw_input}"
                     + ("  (its rendered sensors with the paper recipe)" if s.raw_input else ""))
    lines.append("trainer fit: override with --config configs/train/NAME.yaml, --set KEY=VALUE "
                 "(e.g. --set optim.steps=100), or render more data with `datagen render --scene NAME`")
    lines.append(describe_plan(path, device, cfg))
    return "\n".join(lines)
