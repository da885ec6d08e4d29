"""Build the data sources of a `TrainConfig`: the training stream and the validation sets."""

from __future__ import annotations

from typing import TYPE_CHECKING

from trainer.data.batches import SourceStream, TrainStream
from trainer.data.errors import DataError
from trainer.data.hypersim import HypersimDataset
from trainer.data.raw_input import RawInput, required_columns
from trainer.data.readers import READERS, open_reader
from trainer.data.shards import ShardDataset

if TYPE_CHECKING:  # annotations only: the data room imports nothing of trainer.run
    from trainer.run.config import SourceConfig, TrainConfig


def check_reader_columns(ds, where: str, kind: str, raw_inputs: list[RawInput]) -> None:
    """Every baked column the raw inputs name must be one the dataset reader ships."""
    for col in (c for ri in raw_inputs for c in ri.required_columns()):
        if col not in ds.available_raw:
            have = ", ".join(sorted(ds.available_raw)) or "none"
            raise DataError(f"{where}: {kind} data has no raw column {col!r} (has: {have})")


def configure_shards(ds: ShardDataset, where: str, raw_inputs: list[RawInput]) -> ShardDataset:
    """Make `ds` read the baked columns and the optional maps the raw inputs use; a geometry-aware
    model on shards without the geometry columns is one error here, not one per sample."""
    cols = [c for ri in raw_inputs for c in ri.columns(ds.available_raw)]
    if cols:
        ds.set_raw_columns(cols)
    lacking = sorted(required_columns({f for ri in raw_inputs for f in ri.frame_fields(ds.available_raw)})
                     - ds.optional_columns)
    if lacking:
        specs = ", ".join(repr(ri.spec) for ri in raw_inputs)
        raise DataError(f"{where}: raw input {specs} runs a geometry-aware sensor model, which needs the "
                        f"shard column(s) {', '.join(lacking)}; these shards have none (schema 1: render "
                        "them again with this datagen), or use the baked column, e.g. column(raw_<sensor>)")
    ds.keep_labels({m for ri in raw_inputs for m in ri.optional_columns(ds.available_raw)})
    return ds


def open_source(sc: SourceConfig, split: str, val_fraction: float, raw_inputs: list[RawInput]):
    """A ShardDataset, HypersimDataset or dataset reader for `sc`, loading the baked columns `raw_inputs` read."""
    if sc.kind in READERS:
        ds = open_reader(sc.kind, sc.path, split, val_fraction, sc.name)
        check_reader_columns(ds, sc.path, sc.kind, raw_inputs)
        return ds
    if sc.kind == "shards":
        return configure_shards(ShardDataset(sc.path, split=split, val_fraction=val_fraction, name=sc.name),
                                sc.path, raw_inputs)
    for ri in raw_inputs:
        for col in ri.required_columns():
            raise DataError(f"{sc.path}: Hypersim trees have no baked sensor column {col!r}")
    return HypersimDataset(sc.path, split=split, split_csv=sc.hypersim_split_csv, val_fraction=val_fraction,
                           name=sc.name)


def build_train_stream(cfg: TrainConfig, micro_batch: int, rank: int = 0, world: int = 1,
                       start_batch: int = 0) -> TrainStream:
    streams = []
    for sc in cfg.data.sources:
        ri = RawInput(sc.raw_input or cfg.data.raw_input)
        ds = open_source(sc, "train", cfg.data.val_fraction, [ri])
        if len(ds) < world:
            raise DataError(f"{sc.path}: {len(ds)} training samples, fewer than {world} ranks")
        order = ds.stream_order(cfg.seed, cfg.data.shuffle_buffer, rank, world)
        streams.append(SourceStream(ds, order, ri, sc.name))
    return TrainStream(streams, [sc.weight for sc in cfg.data.sources], tuple(cfg.data.crop), cfg.data.augment,
                       micro_batch, cfg.seed, start_batch)


def build_val_sets(cfg: TrainConfig, raw_inputs: list[RawInput]) -> list:
    """Held-out sets: shard rows held out by sample id, Hypersim's "val" partition (or hash split)."""
    out = []
    for sc in cfg.data.sources:
        ds = open_source(sc, "val", cfg.data.val_fraction, raw_inputs)
        if len(ds):
            out.append(ds)
    return out
