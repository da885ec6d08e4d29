"""`ShardDataset`: datagen Parquet shards (layout of `datagen.schema`) as a trainer data source.

Reads only the columns it needs (column projection), one row group at a time (a small LRU of
decoded row groups), and decodes rows zero-copy from the Arrow buffers: maps are numpy views of the
nested lists' values (schema version 4) or of the binary values (versions 1-3). Samples are addressed by a
global sample number over (file, row group, row); the train/validation split is decided per row
by a hash of `sample_id`, so it is the same whatever the sharding and never leaks between splits.
The order in which a rank streams samples is `trainer.data.order.StreamOrder` (seeded buffer of
row groups, pure function of (seed, epoch)).

Memory per process (a DataLoader worker) is bounded by the row-group cache: at most `cache_bytes` of
decompressed columns (default `CACHE_BYTES`) and at most `cache_row_groups` row groups. `stream_order`
raises the count to the row groups one shuffle window spans, so that in the trainer's order every row
group is decompressed once per window and process (a window's samples come in random order: a
smaller cache decompresses a row group again for each of its samples, which is what made the loader
slow on version-3 shards of 16-row groups). Version-4 shards have one row per row group by default
(configs/datagen.yaml): every sample is read exactly once, by the one worker that decodes it, and the
cache holds nothing for long (docs/shard_codecs.md "Loader").
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datagen import arrays, schema
from trainer.data.errors import DataError
from trainer.data.order import StreamOrder
from trainer.data.sample import Sample

# columns every training/eval sample needs
CORE_COLUMNS = ("sample_id", "height", "width", "rgb", "depth", "K")
# read only when a sensor model run on the fly needs them: label maps (hole masks) and, for
# geometry-aware models (a ToF with its own pose or grid), NIR reflectance, normals and the rig; the
# sensors a row was rendered with (a randomized preset's recorded draw, for its on-the-fly run);
# and, for the per-package report of `trainer eval`, the scene description
LABEL_COLUMNS = ("instance", "semantic")
CACHE_BYTES = 768 * 2**20  # decompressed row groups one process keeps (docs/shard_codecs.md "Loader")
OPTIONAL_COLUMNS = (LABEL_COLUMNS + ("nir", "normal", "rig_json") + tuple(schema.MATERIAL_COLUMNS)
                    + ("sensors_json", "scene_json"))


def is_validation(sample_id: str, fraction: float) -> bool:
    """Stable held-out split: the first 8 bytes of BLAKE2b(sample_id) as a uniform number in [0, 1)."""
    if fraction <= 0:
        return False
    h = int.from_bytes(hashlib.blake2b(sample_id.encode("utf-8"), digest_size=8).digest(), "little")
    return h / 2.0**64 < fraction


def find_shards(path: str | Path) -> list[Path]:
    """A shard file, a folder (searched recursively for *.parquet, temporaries skipped) or a glob."""
    p = Path(path)
    if p.is_file():
        return [p]
    if p.is_dir():
        files = sorted(f for f in p.rglob("*.parquet") if f.is_file())
    else:
        files = sorted(Path(".").glob(str(path))) if any(c in str(path) for c in "*?[") else []
    if not files:
        raise DataError(f"{path}: no Parquet shards found")
    return files


def _buf(arr: pa.Array, i: int) -> np.ndarray | None:
    """Zero-copy uint8 view of binary element i of a binary / large_binary array (None when null).

    Reads the offsets and data buffers directly: `arr[i].as_buffer()` goes through a Scalar, which
    copies the value (1.2 MB per 640x480 float32 map, the largest single cost of decoding a row)."""
    if arr.null_count and not arr[i].is_valid:
        return None
    if not (pa.types.is_binary(arr.type) or pa.types.is_large_binary(arr.type)):  # e.g. binary_view
        return np.frombuffer(arr[i].as_buffer(), np.uint8)
    _, offsets, data = arr.buffers()[:3]
    wide = pa.types.is_large_binary(arr.type)
    item = 8 if wide else 4
    lo, hi = np.frombuffer(offsets, np.int64 if wide else np.int32, count=2, offset=(arr.offset + i) * item)
    if data is None:  # every value of the array is empty
        return np.zeros(0, np.uint8)
    return np.frombuffer(data, np.uint8, count=int(hi - lo), offset=int(lo))


def _check_depth(a: np.ndarray, where: str, name: str) -> None:
    """Depth-convention guard (finite, >= 0) in two reductions: NaN propagates through min and max,
    +inf shows in the max and -inf or a negative value in the min."""
    if a.size and not (a.min() >= 0 and a.max() < np.inf):
        raise DataError(f"{where}: {name} holds NaN, inf or negative values")


class ShardDataset:
    """Shards under `path` as a list of samples.

    split: "train" (rows not held out), "val" (rows held out by `is_validation`) or "all".
    raw_columns: baked sensor columns (e.g. "raw_tof_ds77c") to load; missing ones are an error.
    labels: True: also read instance / semantic (needed by on-the-fly hole masks); False: neither;
        or the names of the optional columns to read (`OPTIONAL_COLUMNS`; skipping one saves
        decompressing an HxW array per row).
    """

    def __init__(self, path: str | Path, split: str = "train", val_fraction: float = 0.0,
                 raw_columns: tuple[str, ...] | list[str] = (), name: str = "", cache_row_groups: int = 8,
                 labels: bool | tuple[str, ...] | list[str] = True, cache_bytes: int = CACHE_BYTES):
        if split not in ("train", "val", "all"):
            raise ValueError(f"split must be train, val or all, got {split!r}")
        self.path = Path(path)
        self.name = name or self.path.name
        self.split = split
        self.files = find_shards(path)
        self.raw_columns = tuple(raw_columns)
        for c in self.raw_columns:
            if not c.startswith(schema.RAW_PREFIX):
                raise DataError(f"{c!r}: baked sensor columns are named {schema.RAW_PREFIX}<sensor>")
        self._pf: dict[int, pq.ParquetFile] = {}
        self.available_raw: set[str] | None = None
        self.columns: list[str] = []
        self._optional_present: list[str] = []
        if not isinstance(labels, bool) and set(labels) - set(OPTIONAL_COLUMNS):
            raise ValueError(f"labels must be True, False or names among {', '.join(OPTIONAL_COLUMNS)}, "
                             f"got {list(labels)}")
        units_file, units_rg, units_rows = [], [], []
        for fi, f in enumerate(self.files):
            pf = self._open(fi)
            names = set(pf.schema_arrow.names)
            missing = [c for c in CORE_COLUMNS + self.raw_columns if c not in names]
            if missing:
                have = ", ".join(sorted(names))
                raise DataError(f"{f}: missing shard column(s) {', '.join(missing)} (has: {have})")
            raws = {n for n in names if n.startswith(schema.RAW_PREFIX)}
            self.available_raw = raws if self.available_raw is None else self.available_raw & raws
            if not self.columns:
                self._optional_present = [c for c in OPTIONAL_COLUMNS if c in names]
                wanted = LABEL_COLUMNS if labels is True else (() if labels is False else tuple(labels))
                optional = [c for c in self._optional_present if c in wanted]
                self.columns = list(CORE_COLUMNS) + optional + list(self.raw_columns)
            ids = pf.read(columns=["sample_id"]).column("sample_id").to_pylist()
            start = 0
            for rg in range(pf.metadata.num_row_groups):
                n = pf.metadata.row_group(rg).num_rows
                rows = np.arange(n, dtype=np.int64)
                if split != "all":
                    held = np.array([is_validation(s, val_fraction) for s in ids[start:start + n]], bool)
                    rows = rows[held] if split == "val" else rows[~held]
                start += n
                units_file.append(fi)
                units_rg.append(rg)
                units_rows.append(rows)
        self._unit_file = np.array(units_file, np.int64)
        self._unit_rg = np.array(units_rg, np.int64)
        self._unit_rows = units_rows
        self.unit_sizes = np.array([len(r) for r in units_rows], np.int64)
        self._unit_start = np.concatenate([[0], np.cumsum(self.unit_sizes)]).astype(np.int64)
        self._cache: OrderedDict[tuple[int, int], pa.Table] = OrderedDict()
        self._cache_size = max(1, int(cache_row_groups))
        self._cache_bytes = max(1, int(cache_bytes))
        self._cached_nbytes = 0
        self.peak_cache_nbytes = 0  # the most decompressed bytes this process held at once

    # -- indexing -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._unit_start[-1])

    def _open(self, fi: int) -> pq.ParquetFile:
        if fi not in self._pf:
            try:
                self._pf[fi] = pq.ParquetFile(self.files[fi])
            except (OSError, pa.ArrowInvalid) as e:
                raise DataError(f"{self.files[fi]}: not a readable Parquet file: {e}") from None
        return self._pf[fi]

    def __getstate__(self):
        # ParquetFile handles and cached tables are per process (DataLoader workers reopen them).
        d = dict(self.__dict__)
        d["_pf"], d["_cache"], d["_cached_nbytes"] = {}, OrderedDict(), 0
        return d

    def stream_order(self, seed: int, buffer: int, rank: int = 0, world: int = 1, shuffle: bool = True) -> StreamOrder:
        """The rank's sample order; the cache is sized to hold the row groups of one shuffle window (the
        units gathered until they hold `buffer` samples: at most buffer / smallest unit + 1 of them)."""
        sizes = self.unit_sizes[self.unit_sizes > 0]
        if sizes.size and sizes.max() > 1:  # single-row units are read once an epoch: nothing to keep
            self._cache_size = max(self._cache_size, int(np.ceil(buffer / sizes.min())) + 2)
        return StreamOrder(self.unit_sizes, seed, buffer, rank, world, shuffle)

    def locate(self, g: int) -> tuple[int, int, int]:
        """Global sample number -> (file index, row group, row in the row group)."""
        if not 0 <= g < len(self):
            raise IndexError(f"sample {g} outside [0, {len(self)})")
        u = int(np.searchsorted(self._unit_start, g, side="right") - 1)
        return int(self._unit_file[u]), int(self._unit_rg[u]), int(self._unit_rows[u][g - self._unit_start[u]])

    def _row_group(self, fi: int, rg: int) -> pa.Table:
        key = (fi, rg)
        t = self._cache.get(key)
        if t is not None:
            self._cache.move_to_end(key)
            return t
        try:
            t = self._open(fi).read_row_group(rg, columns=self.columns, use_threads=False).combine_chunks()
        except (OSError, pa.ArrowException) as e:
            raise DataError(f"{self.files[fi]}: row group {rg} unreadable: {e}") from None
        self._cache[key] = t
        self._cached_nbytes += t.nbytes
        while len(self._cache) > 1 and (len(self._cache) > self._cache_size or self._cached_nbytes > self._cache_bytes):
            self._cached_nbytes -= self._cache.popitem(last=False)[1].nbytes
        self.peak_cache_nbytes = max(self.peak_cache_nbytes, self._cached_nbytes)
        return t

    def clear_cache(self) -> None:
        self._cache.clear()
        self._cached_nbytes = 0

    # -- decoding -------------------------------------------------------------------------------
    def __getitem__(self, g: int) -> Sample:
        fi, rg, row = self.locate(g)
        t = self._row_group(fi, rg)
        where = f"{self.files[fi]}"

        def col(name: str) -> pa.Array:
            c = t.column(name)
            return c.chunk(0) if c.num_chunks == 1 else c.combine_chunks()

        sid = col("sample_id")[row].as_py()
        h, w = int(col("height")[row].as_py()), int(col("width")[row].as_py())
        where = f"{where}: sample {sid}"
        rgb_buf = _buf(col("rgb").field("bytes"), row)
        if rgb_buf is None or rgb_buf.size == 0:
            raise DataError(f"{where}: rgb has no image bytes")
        if bytes(rgb_buf[:4]) == schema.QOI_MAGIC:  # schema version 3
            try:
                rgb = schema.decode_rgb(rgb_buf)
            except ValueError as e:
                raise DataError(f"{where}: {e}") from None
        else:  # versions 1-2: PNG, decoded straight to RGB order (no cvtColor pass)
            rgb = cv2.imdecode(rgb_buf, cv2.IMREAD_COLOR_RGB)
        if rgb is None or rgb.ndim != 3 or rgb.shape != (h, w, 3):
            raise DataError(f"{where}: rgb is not a {h}x{w} colour QOI or PNG image")

        def array(name: str) -> np.ndarray:
            """A map column's (h, w[, c]) array: a zero-copy view of the Arrow values (version 4: nested
            lists) or of the stored bytes (versions 1-3: labels uint16, or int32 before version 3)."""
            c = col(name)
            try:
                if arrays.is_map_type(c.type):
                    a = arrays.view(c, row)
                    if a is not None:
                        return schema.map_value(name, a, h, w)
                else:
                    buf = _buf(c, row)
                    if buf is not None:
                        return schema.decode_map(name, buf, h, w)
            except ValueError as e:
                raise DataError(f"{where}: column {name}: {e}") from None
            raise DataError(f"{where}: column {name} is null")

        depth = array("depth")
        _check_depth(depth, where, "depth")
        K = np.asarray(col("K")[row].as_py(), np.float64)
        if K.shape != (9,):
            raise DataError(f"{where}: K must have 9 values, got {K.shape}")
        names = t.column_names
        raw = {}
        for c in self.raw_columns:
            r = array(c)
            _check_depth(r, where, c)
            raw[c] = r
        normal = array("normal") if "normal" in names else None
        # optional: older version-2 shards have none
        unit = {c: schema.unit_from_q(array(c)) for c in schema.MATERIAL_COLUMNS if c in names}
        def text(name: str, decode, empty: str):
            """A JSON text column decoded (None when the shard has no such column)."""
            if name not in names:
                return None
            try:
                return decode(col(name)[row].as_py() or empty)
            except (ValueError, TypeError) as e:
                raise DataError(f"{where}: column {name}: {e}") from None

        rig = text("rig_json", schema.decode_rig, "")
        scene = text("scene_json", json.loads, "null")
        recorded = text("sensors_json", json.loads, "{}")
        return Sample(
            key=sid, rgb=rgb, depth=depth, K=K.reshape(3, 3), scene=scene, sensors=recorded,
            instance=array("instance") if "instance" in names else None,
            semantic=array("semantic") if "semantic" in names else None,
            raw=raw, source=self.name, normal=normal, nir=array("nir") if "nir" in names else None, rig=rig,
            roughness=unit.get("roughness"), metallic=unit.get("metallic"),
        )

    @property
    def optional_columns(self) -> set[str]:
        """Optional columns (`OPTIONAL_COLUMNS`) every shard of this dataset has."""
        return set(self._optional_present)

    def set_raw_columns(self, columns: list[str] | tuple[str, ...]) -> None:
        """Load these baked sensor columns too (each must exist in every shard)."""
        columns = tuple(dict.fromkeys(columns))
        missing = [c for c in columns if c not in (self.available_raw or set())]
        if missing:
            have = ", ".join(sorted(self.available_raw or [])) or "none"
            raise DataError(f"{self.path}: missing shard column(s) {', '.join(missing)} (raw columns: {have})")
        base = [c for c in self.columns if c not in self.raw_columns]
        self.raw_columns = columns
        self.columns = base + list(columns)
        self.clear_cache()

    def keep_labels(self, names) -> None:
        """Read only these optional columns (`OPTIONAL_COLUMNS`; those a shard lacks are skipped):
        each one skipped saves decompressing an HxW array per row."""
        names = set(names)
        unknown = names - set(OPTIONAL_COLUMNS)
        if unknown:
            raise ValueError(f"optional columns are {', '.join(OPTIONAL_COLUMNS)}, got {', '.join(sorted(unknown))}")
        present = set(self._optional_present)
        self.columns = [c for c in self.columns if c not in OPTIONAL_COLUMNS]
        self.columns[len(CORE_COLUMNS):len(CORE_COLUMNS)] = [c for c in OPTIONAL_COLUMNS if c in names & present]
        self.clear_cache()

    def sensor_params(self, g: int) -> dict:
        """The sensors_json of sample `g`: what produced its baked raw_ columns. Per row: a
        randomized preset (`sensors.randomize`) records each row's own draw, so no row speaks for
        the dataset (the Parquet dictionary encoding only deduplicates equal strings)."""
        fi, rg, row = self.locate(g)
        pf = self._open(fi)
        if "sensors_json" not in pf.schema_arrow.names:
            return {}
        t = pf.read_row_group(rg, columns=["sensors_json"])
        return json.loads(t.column("sensors_json")[row].as_py() or "{}")
