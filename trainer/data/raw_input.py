"""Raw-depth input per sample: what the sparse/holey `depth` input of the model is made from.

A spec is a weighted mixture of components, one drawn per sample from the sample's own seeded
generator (so sample i gets the same draw in every run, worker and rank):

    spec      := component ('+' component)*
    component := [weight '*'] body                 weight > 0; the weights are normalised
    body      := 'column(' raw_<name> ')' | 'column:' raw_<name> | raw_<name> | 'native'
               | 'paper' | <sensor preset> | <sensors grammar chain>

- `column(raw_tof_ds77c)`: the sensor column baked into the shard at render time (what the
  renderer-side ToF, LiDAR or Mixed model measured with the scene's full geometry).
- `native`: the column raw_native, a real dataset's own sparse input (KITTI velodyne_raw, VOID
  points, a capture folder's raw/; `trainer.data.readers`) or a `trainer import`ed shard's.
- `paper`: the Any2Full training recipe (§3.3 "Training Data"): with probability 1/2 random
  sampling of valid pixels (100 to 2000 points, the OMNI-DC range), otherwise hole sampling
  (RDF-GAN highlight / black / spatter / semantic masks): `PAPER_RECIPE` in the sensors grammar.
- a preset name (`sensors.names()`, e.g. "holes", "tof_ds77c"): applied on the fly to a `Frame`
  built from the sample; a shard that carries the baked column raw_<name> gives that instead. A
  randomized preset ("tof_any") runs with the camera the row records for it (its `sensors_json`
  entry raw_<name>: the render's own draw, whatever the preset file says today); a row without one
  (another dataset, a source without sensors_json) draws from (S, i) of its id `<scene>/<S>/<i>`
  with today's preset file (`sample_seed_index`), which is the render's draw while the file is
  unchanged.
- anything else: a `sensors.parse_pattern` chain, e.g. "random(100~2000)" or "range(20~80)|random(500)".

Example: `0.5*column(raw_tof_ds77c) + 0.25*random(100~2000) + 0.25*hole`.

A spec without a column or preset component is handed whole to `sensors.parse_pattern`, whose
`Pattern` makes the per-sample draw itself (the behaviour, and the random stream, of earlier
versions). With one, the draw is `rng.choice` over the normalised weights, then the component runs
on the same generator.

On-the-fly models run on a `Frame` rebuilt from the sample (`sample_frame`): rgb, depth, K, the
label maps, and, where the shard stores them (schema 2), camera-frame normals, NIR reflectance,
the sensor rig and a `scenes.gbuffer_raycast.GBufferRayCaster` over that G-buffer, so a ToF with a
baseline or its own grid (the Mixed pattern) measures the sample's geometry; and the material
roughness / metallic maps (optional columns), so the ToF's specular term runs as at render time. A model that needs a
field the sample lacks raises one `DataError` naming the missing column, never an empty input.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from datagen import schema
from scenes.frame import Frame
from trainer.data.errors import DataError
from trainer.data.sample import Sample, key_hash

PAPER_RECIPE = "0.5*random(100~2000)+0.5*hole"
RAW_SALT = 0x5241  # "RA": keeps raw-input generators apart from augmentation ones

_EYE4 = np.eye(4)
_WEIGHT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*\*(.*)$", re.S)
_COLUMN_CALL = re.compile(r"^column\s*\(\s*([A-Za-z0-9_.\-]+)\s*\)$")

# Frame field a sensor reads (sensors.base.FRAME_READS) -> the shard column that carries it
FIELD_COLUMNS = {"instance": "instance", "semantic": "semantic", "normal": "normal",
                 "nir_reflectance": "nir", "rig": "rig_json", "raycaster": "normal",
                 "roughness": "roughness", "metallic": "metallic"}


def required_columns(fields) -> set[str]:
    """Shard columns without which a model reading Frame `fields` cannot run: the geometry. (Label
    maps and the rig are optional: a missing map reads as background, a missing rig entry places
    the sensor at its preset offset.)"""
    return {"normal", "nir"} if set(fields) & {"normal", "nir_reflectance", "raycaster"} else set()


def sample_frame(s: Sample, fields: tuple[str, ...] | set[str] = ()) -> Frame:
    """A sensors `Frame` over a decoded sample, in the sample's camera frame (T_world_cam = I).

    `fields` are the Frame fields the sensor will read (`Sensor.reads`); each must be present in the
    sample (else `DataError` naming the shard column). Fields not asked for are zero / absent."""
    h, w = s.height, s.width
    missing = sorted(required_columns(fields) - {c for c, v in (("normal", s.normal), ("nir", s.nir)) if v is not None})
    if missing:
        raise DataError(f"{s.source}: sample {s.key} has no column {', '.join(missing)}, which the sensor model "
                        "needs (render shards with this version of datagen: schema 2 stores them; "
                        "Hypersim trees have none), or use the baked column")
    if required_columns(fields) and not s.normal.any():  # all zero everywhere: no geometry was stored
        raise DataError(f"{s.source}: sample {s.key} has all-zero normals (a capture imported with `trainer import` "
                        "carries no geometry): the sensor model cannot run on it; use a baked or native column")
    zeros_i = np.zeros((h, w), np.int32)
    normal = s.normal if s.normal is not None else np.broadcast_to(np.zeros(3, np.float32), (h, w, 3))
    nir = s.nir if s.nir is not None else np.broadcast_to(np.float32(0.0), (h, w))
    # material maps (optional columns; without them the ToF's specular term is left out)
    rough = s.roughness if "roughness" in fields else None
    metal = s.metallic if rough is not None and "metallic" in fields else None
    if metal is not None and not metal.any():
        metal = None  # all dielectric: the radiometry's cheaper path
    raycaster = None
    if "raycaster" in fields:
        from scenes.gbuffer_raycast import GBufferRayCaster

        raycaster = GBufferRayCaster(s.depth, normal, nir, s.K, _EYE4, s.instance, s.semantic, rough, metal)
    return Frame(
        rgb=s.rgb, depth=s.depth, normal=normal,
        instance=s.instance if s.instance is not None else zeros_i,
        semantic=s.semantic if s.semantic is not None else zeros_i,
        nir_reflectance=nir, K=s.K, T_world_cam=_EYE4, raycaster=raycaster,
        rig=dict(s.rig or {}), scene_name=s.source, roughness=rough, metallic=metal,
    )


def sample_seed_index(key: str) -> tuple[int, int]:
    """(dataset seed S, sample index i) of a datagen sample id `<scene>/<S>/<i>`: what a randomized
    preset's per-sample draw is seeded from at render time (`sensors.Sensor.drawn`), so the draw on
    the fly is the render's. Other keys (Hypersim, readers) give (CRC-32 of the key, 0)."""
    parts = key.rsplit("/", 2)
    if len(parts) == 3 and parts[1].isdigit() and parts[2].isdigit():
        return int(parts[1]), int(parts[2])
    return key_hash(key), 0


def sample_sensor(sensor, sample: Sample):
    """The camera a randomized preset runs with on `sample`: the draw its row records (`Sample.sensors`,
    the row's sensors_json entry raw_<name>, rebuilt by `sensors.from_dict`), so a preset file edited
    since the render (a key added, removed or re-ranged, which moves every later draw of the stream)
    changes nothing for rendered rows; without a record, today's preset drawn for (S, i) of the
    sample id (`sample_seed_index`). A fixed preset is returned as it is."""
    import sensors

    if not getattr(sensor, "randomized", False):
        return sensor
    rec = (sample.sensors or {}).get(schema.raw_column(sensor.name))
    if rec:
        try:
            return sensors.from_dict(rec, sensor.name)
        except ValueError as e:  # sensors.SensorConfigError
            raise DataError(f"{sample.source}: sample {sample.key}: its sensors_json entry "
                            f"{schema.raw_column(sensor.name)} is not a sensor this version can build: {e}") from None
    return sensor.drawn(*sample_seed_index(sample.key))


def eval_rng(seed: int, key: str, pattern: str) -> np.random.Generator:
    """Generator for sample `key` under `pattern`: identical in every evaluation run."""
    return np.random.default_rng([int(seed), key_hash(key), key_hash(pattern), RAW_SALT])


@dataclass
class _Component:
    """One mixture component: a baked column, or a sensor model run on the fly (`fn`), which may
    prefer a baked column of the same name when the shard has it."""

    text: str
    weight: float
    column: str | None = None
    fn: object = None  # sensors.Sensor | sensors.grammar.Pattern
    prefer_column: str | None = None
    paper: bool = False  # the paper recipe, itself a two-term mixture (nested, so drawn by its Pattern)
    fields: frozenset = frozenset()  # Frame fields its sensors read (set once: read on every sample)

    def sensors(self) -> list:
        if self.fn is None:
            return []
        return [x for chain in self.fn.terms for x in chain] if hasattr(self.fn, "terms") else [self.fn]


def _split_top_level(spec: str) -> list[str]:
    """Split at '+' outside parentheses (a grammar chain such as "random(1e+3)" keeps its '+')."""
    parts, depth, start = [], 0, 0
    for i, c in enumerate(spec):
        if c == "(":
            depth += 1
        elif c == ")":
            depth -= 1
        elif c == "+" and depth == 0 and not (i > 0 and spec[i - 1] in "eE" and i > 1 and spec[i - 2].isdigit()):
            parts.append(spec[start:i])
            start = i + 1
    parts.append(spec[start:])
    return parts


class RawInput:
    """Callable spec -> (sample, rng) -> (H, W) float32 raw depth (metres, 0 = missing)."""

    def __init__(self, spec: str):
        import sensors

        self.spec = spec.strip()
        self._whole = None  # a pure grammar spec: one sensors Pattern draws its own term
        comps: list[_Component] = []
        try:
            for text in _split_top_level(self.spec):
                comps.append(self._component(text, sensors))
        except ValueError as e:  # sensors.SensorConfigError is a ValueError
            raise DataError(f"raw input {self.spec!r}: {e}") from None
        if self.spec == "paper" or not any(c.column or c.prefer_column or c.paper for c in comps):
            try:
                self._whole = sensors.parse_pattern(PAPER_RECIPE if self.spec == "paper" else self.spec)
            except ValueError as e:
                raise DataError(f"raw input {self.spec!r}: {e}") from None
        for c in comps:
            c.fields = frozenset(f for sensor in c.sensors() for f in sensor.reads)
        self._all_fields = frozenset().union(*(c.fields for c in comps))
        self.components = comps
        total = sum(c.weight for c in comps)
        self.weights = np.array([c.weight / total for c in comps], np.float64)

    @staticmethod
    def _component(text: str, sensors) -> _Component:
        weight = 1.0
        m = _WEIGHT.match(text)
        body = text
        if m:
            weight, body = float(m.group(1)), m.group(2)
        body = body.strip()
        if not body:
            raise ValueError(f"empty component in {text!r}")
        if not (math.isfinite(weight) and weight > 0):
            raise ValueError(f"component {text.strip()!r}: weights must be positive numbers, got {m.group(1)}")
        cm = _COLUMN_CALL.match(body)
        col = cm.group(1) if cm else (body.split(":", 1)[1].strip() if body.startswith("column:") else None)
        if col is None and body.startswith(schema.RAW_PREFIX):
            col = body
        if col is not None:
            return _Component(text, weight, column=col if col.startswith(schema.RAW_PREFIX) else schema.raw_column(col))
        if body == "native":
            return _Component(text, weight, column=schema.raw_column("native"))
        if body == "paper":
            return _Component(text, weight, fn=sensors.parse_pattern(PAPER_RECIPE), paper=True)
        if body in sensors.names():
            return _Component(text, weight, fn=sensors.get(body), prefer_column=schema.raw_column(body))
        return _Component(text, weight, fn=sensors.parse_pattern(body))

    # -- what a source must load -------------------------------------------------------------------
    def _uses_column(self, c: _Component, available: set[str] | None) -> str | None:
        if c.column is not None:
            return c.column
        if c.prefer_column is not None and available and c.prefer_column in available:
            return c.prefer_column
        return None

    @property
    def column(self) -> str | None:
        """The baked column, when the spec is exactly one column component."""
        return self.components[0].column if len(self.components) == 1 else None

    def required_columns(self) -> list[str]:
        """Baked columns the spec names explicitly (each must exist in a shard source)."""
        return [c.column for c in self.components if c.column is not None]

    def columns(self, available: set[str] | None) -> list[str]:
        """Baked columns this spec reads, given the columns a source has (None: not a shard source)."""
        return list(dict.fromkeys(col for c in self.components if (col := self._uses_column(c, available))))

    def frame_fields(self, available: set[str] | None) -> set[str]:
        """Frame fields the on-the-fly components read (`sensors.base.FRAME_READS`)."""
        return set().union(*(c.fields for c in self.components if self._uses_column(c, available) is None))

    def needs_frame(self, available: set[str] | None) -> bool:
        """True when some component runs a sensor model on the decoded sample."""
        return any(c.fn is not None and self._uses_column(c, available) is None for c in self.components)

    def optional_columns(self, available: set[str] | None) -> tuple[str, ...]:
        """The optional shard columns (labels, normal, nir, rig_json) the on-the-fly models read, and
        sensors_json when one of them is a randomized preset (its camera is the row's recorded draw)."""
        fields = self.frame_fields(available)
        recorded = any(getattr(x, "randomized", False) for c in self.components
                       if self._uses_column(c, available) is None for x in c.sensors())
        return tuple(sorted({FIELD_COLUMNS[f] for f in fields} | required_columns(fields)
                            | ({"sensors_json"} if recorded else set())))

    def label_maps(self, available: set[str] | None) -> tuple[str, ...]:
        """The label maps ("instance", "semantic") the on-the-fly models read (`Sensor.reads`)."""
        return tuple(c for c in self.optional_columns(available) if c in ("instance", "semantic"))

    # -- per sample ------------------------------------------------------------------------------
    def draw(self, sample: Sample, rng: np.random.Generator) -> tuple[int, np.ndarray]:
        """(component index, raw depth) for one sample; the index is -1 for a pure grammar spec."""
        if self._whole is not None:
            return -1, self._run(self._whole, sample, rng, self._all_fields)
        k = int(rng.choice(len(self.components), p=self.weights)) if len(self.components) > 1 else 0
        c = self.components[k]
        col = c.column if c.column is not None else (c.prefer_column if c.prefer_column in sample.raw else None)
        if col is not None:
            if col not in sample.raw:
                raise DataError(f"{sample.source}: sample {sample.key} has no column {col}")
            return k, sample.raw[col]
        return k, self._run(c.fn, sample, rng, c.fields)

    def _run(self, fn, sample: Sample, rng: np.random.Generator, fields: frozenset) -> np.ndarray:
        if getattr(fn, "randomized", False):  # a randomized preset: this sample's camera, as rendered
            fn = sample_sensor(fn, sample)
        frame = sample_frame(sample, fields)
        try:
            out = fn(frame, rng)
        except ValueError as e:
            raise DataError(f"{sample.source}: sample {sample.key}: raw input {self.spec!r}: {e}") from None
        d = np.asarray(out.depth, np.float32)
        if d.shape != sample.depth.shape:
            raise DataError(f"raw input {self.spec!r} returned {d.shape}, expected {sample.depth.shape}")
        return d

    def __call__(self, sample: Sample, rng: np.random.Generator) -> np.ndarray:
        return self.draw(sample, rng)[1]
