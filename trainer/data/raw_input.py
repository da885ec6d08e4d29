"""Raw-depth input per sample: what the sparse/holey `depth` input of the model is made from.

A spec is one of
- "paper": the Any2Full training recipe (§3.3 "Training Data"): per sample, with probability 1/2
  random sampling of valid pixels with a density drawn per sample (100 to 2000 points, the
  OMNI-DC training range), otherwise hole sampling (RDF-GAN style highlight / black / spatter /
  semantic masks). Expressed in the sensors grammar as `PAPER_RECIPE`.
- "column:raw_<name>" or "raw_<name>": the sensor column baked into the shard at render time
  (ToF, LiDAR, Mixed need scene geometry and only exist this way).
- a sensors preset name ("holes", "range_20_80", "random_500", "sfm_orb", ...): applied on the fly
  to a `Frame` built from the sample; if the shard carries the baked column raw_<name>, that one is
  used instead (it is what the renderer-side sensor produced, geometry included).
- any other string: a `sensors.parse_pattern` grammar, e.g. "0.5*random(100~2000)+0.5*hole".

Image-space sensor models read only rgb, depth, instance, semantic and K (the sensors contract),
so the Frame built here has zero normals / NIR and no ray caster.
"""

from __future__ import annotations

import numpy as np

from datagen import schema
from scenes.frame import Frame
from trainer.data.errors import DataError
from trainer.data.sample import Sample, key_hash

PAPER_RECIPE = "0.5*random(100~2000)+0.5*hole"
RAW_SALT = 0x5241  # "RA": keeps raw-input generators apart from augmentation ones

_EYE4 = np.eye(4)


def sample_frame(s: Sample) -> Frame:
    """A sensors `Frame` over a decoded sample (no geometry: normals and NIR are zero)."""
    h, w = s.height, s.width
    zeros_i = np.zeros((h, w), np.int32)
    return Frame(
        rgb=s.rgb, depth=s.depth,
        normal=np.broadcast_to(np.zeros(3, np.float32), (h, w, 3)),
        instance=s.instance if s.instance is not None else zeros_i,
        semantic=s.semantic if s.semantic is not None else zeros_i,
        nir_reflectance=np.broadcast_to(np.float32(0.0), (h, w)),
        K=s.K, T_world_cam=_EYE4, raycaster=None, scene_name=s.source,
    )


def eval_rng(seed: int, key: str, pattern: str) -> np.random.Generator:
    """Generator for sample `key` under `pattern`: identical in every evaluation run."""
    return np.random.default_rng([int(seed), key_hash(key), key_hash(pattern), RAW_SALT])


class RawInput:
    """Callable spec -> (sample, rng) -> (H, W) float32 raw depth (metres, 0 = missing)."""

    def __init__(self, spec: str):
        import sensors

        self.spec = spec.strip()
        self.column: str | None = None
        self.prefer_column: str | None = None
        self._fn = None
        try:
            if self.spec == "paper":
                self._fn = sensors.parse_pattern(PAPER_RECIPE)
            elif self.spec.startswith("column:") or self.spec.startswith(schema.RAW_PREFIX):
                col = self.spec.split(":", 1)[1] if self.spec.startswith("column:") else self.spec
                self.column = col if col.startswith(schema.RAW_PREFIX) else schema.raw_column(col)
            elif self.spec in sensors.names():
                self._fn = sensors.get(self.spec)
                self.prefer_column = schema.raw_column(self.spec)
            else:
                self._fn = sensors.parse_pattern(self.spec)
        except ValueError as e:  # sensors.SensorConfigError is a ValueError
            raise DataError(f"raw input {self.spec!r}: {e}") from None

    def columns(self, available: set[str] | None) -> list[str]:
        """Baked columns this spec reads, given the columns a source has (None: not a shard source)."""
        if self.column is not None:
            return [self.column]
        if self.prefer_column is not None and available and self.prefer_column in available:
            return [self.prefer_column]
        return []

    def needs_frame(self, available: set[str] | None) -> bool:
        """True when the spec runs a sensor model on the decoded sample (so label maps are needed)."""
        return self._fn is not None and not self.columns(available)

    def label_maps(self, available: set[str] | None) -> tuple[str, ...]:
        """The label maps ("instance", "semantic") the on-the-fly sensor model reads; () when the
        spec uses a baked column. Only the hole model reads labels (`sensors.holes.label_maps_read`);
        every other image-space model acts on rgb, depth and K alone."""
        if not self.needs_frame(available):
            return ()
        from sensors.holes import label_maps_read

        chains = self._fn.terms if hasattr(self._fn, "terms") else ((self._fn,),)
        out: set[str] = set()
        for chain in chains:
            for sensor in chain:
                if sensor.model == "holes":
                    out.update(label_maps_read(sensor.params))
        return tuple(sorted(out))

    def __call__(self, sample: Sample, rng: np.random.Generator) -> np.ndarray:
        if self.column is not None:
            if self.column not in sample.raw:
                raise DataError(f"{sample.source}: sample {sample.key} has no column {self.column}")
            return sample.raw[self.column]
        if self.prefer_column is not None and self.prefer_column in sample.raw:
            return sample.raw[self.prefer_column]
        try:
            out = self._fn(sample_frame(sample), rng)
        except ValueError as e:
            raise DataError(f"{sample.source}: sample {sample.key}: raw input {self.spec!r}: {e}") from None
        d = np.asarray(out.depth, np.float32)
        if d.shape != sample.depth.shape:
            raise DataError(f"raw input {self.spec!r} returned {d.shape}, expected {sample.depth.shape}")
        return d
