"""One sample row: generate the scene -> render camera 0 -> apply each sensor -> encode the row.

Sample i of a run is a pure function of (SampleSpec, i): every seed comes from
`datagen.seeding.derive(spec.seed, i)`, so the row is the same on any worker, engine or machine.
Nothing here knows about shards, pools or Ray.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from datagen import schema, seeding


class SampleError(RuntimeError):
    """A sample could not be produced (after its retry); names the sample index."""

    def __init__(self, index: int, detail: str):
        super().__init__(f"sample {index} failed: {detail}")
        self.index = index
        self.detail = detail

    def __reduce__(self):  # picklable across processes (Ray returns task exceptions by pickle)
        return (SampleError, (self.index, self.detail))


@dataclass(frozen=True)
class SampleSpec:
    """Everything that determines the rows of a run (besides the sample index).

    scene: scene generator name (`scenes.generate`).
    seed: global seed S.
    config: scene-config overrides merged over the scene's defaults (e.g. {"width": 64, "height": 48}).
    sensors: sensor preset names (`sensors.get`); each becomes a `raw_<name>` column.
    spp: samples per pixel of the RGB path tracer; denoise: OIDN on the RGB.
    scene_defaults: the scene config the dataset recorded (its manifest's `scene_defaults`), used instead of
        the scene's YAML when set: resuming a dataset made before a key was added (datagen.render_plan).
    sensor_dicts: the sensors the dataset recorded (its manifest's `sensors` entries, {"name", "model",
        "params"[, "randomize"]}), used instead of the presets of those names when set, likewise.
    """

    scene: str
    seed: int
    config: dict = field(default_factory=dict)
    sensors: tuple[str, ...] = ()
    spp: int = 4
    denoise: bool = True
    scene_defaults: dict | None = None
    sensor_dicts: tuple = ()

    def sensor_objects(self) -> dict:
        """{name: sensors.Sensor}: the recorded ones (`sensor_dicts`) where given, else the presets."""
        import sensors

        rec = {d["name"]: d for d in self.sensor_dicts}
        return {name: sensors.from_dict({k: v for k, v in rec[name].items() if k != "name"}, name) if name in rec
                else sensors.get(name) for name in self.sensors}

    def sensor_models(self) -> dict[str, str]:
        """{sensor name: model name} of the sensors (selects each sensor's auxiliary shard columns)."""
        return {name: s.model for name, s in self.sensor_objects().items()}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["sensors"] = list(self.sensors)
        d["sensor_dicts"] = list(self.sensor_dicts)
        return d

    @staticmethod
    def from_dict(d: dict) -> SampleSpec:
        return SampleSpec(scene=d["scene"], seed=int(d["seed"]), config=dict(d.get("config", {})),
                          sensors=tuple(d.get("sensors", ())), spp=int(d.get("spp", 4)),
                          denoise=bool(d.get("denoise", True)), scene_defaults=d.get("scene_defaults"),
                          sensor_dicts=tuple(d.get("sensor_dicts", ())))


def _finite_nonneg(name: str, a: np.ndarray, index: int) -> None:
    # two reductions in the usual case: NaN propagates through min, so min >= 0 and max < inf hold
    # exactly when every value is finite and non-negative
    if a.size == 0 or (a.min() >= 0 and a.max() < np.inf):
        return
    bad = ~np.isfinite(a) | (a < 0)
    if bad.any():
        raise ValueError(f"sample {index}: {name} has {int(bad.sum())} non-finite or negative pixels")


def _aux_values(name: str, model: str | None, raw, h: int, w: int, index: int) -> dict:
    """The auxiliary columns (`schema.AUX_COLUMNS`) of sensor `name` from its RawDepth extras."""
    out = {}
    for col, (kind, dt) in schema.aux_columns(name, model).items():
        ex = raw.extras
        if kind == "map":
            key = schema.MAP_EXTRAS[col[:-len(name)]]
            a = np.asarray(ex.get(key))
            if key not in ex or a.shape != (h, w):
                raise ValueError(f"sample {index}: sensor {name} ({model}) must return an (H, W) {key!r} extra")
            if a.dtype.kind == "f":
                _finite_nonneg(f"{key} of {name}", a, index)
            out[col] = schema.encode_array(a, dt)
        elif kind == "points":
            pts = np.asarray(ex["points_sensor"], np.float32).reshape(-1, 3)
            table = np.column_stack([pts, np.asarray(ex["intensity"], np.float32),
                                     np.asarray(ex["ring"], np.float32)])
            out[col] = schema.encode_array(table, dt)
        else:  # pose
            out[col] = [float(x) for x in np.asarray(ex["T_cam_sensor"], np.float64).reshape(16)]
    return out


def _material_values(scene, frame) -> dict:
    """The `roughness` / `metallic` columns of camera 0: the frame's own maps when it carries them,
    else each pixel's material by instance id (`sensors.tof_radiometry.instance_materials`)."""
    from sensors.tof_radiometry import instance_materials

    rough, metal = getattr(frame, "roughness", None), getattr(frame, "metallic", None)
    if rough is None or metal is None:
        rough, metal = instance_materials(scene, frame.instance)
    return {"roughness": schema.encode_unit(rough), "metallic": schema.encode_unit(metal)}


def build_row(spec: SampleSpec, index: int, scene, frame, raws: dict, sensors_json: str,
              models: dict[str, str] | None = None) -> dict:
    """Encode one rendered sample as a shard row (`datagen.schema`); rejects NaN/inf/negative depth.
    `models` ({sensor name: model}) selects each sensor's auxiliary columns (amplitude, points)."""
    h, w = frame.depth.shape
    _finite_nonneg("depth", frame.depth, index)
    row = {
        "sample_id": schema.sample_id(spec.scene, spec.seed, index),
        "index": int(index),
        "seed": int(spec.seed),
        "scene": spec.scene,
        "scene_json": scene.to_json(),
        "rig_json": schema.encode_rig(getattr(frame, "rig", {}), frame.T_world_cam),
        "sensors_json": sensors_json,
        "height": int(h),
        "width": int(w),
        "rgb": {"bytes": schema.encode_rgb(frame.rgb), "path": None},
        "depth": schema.encode_array(frame.depth, schema.dtype_of("depth")),
        "instance": schema.encode_array(frame.instance, schema.dtype_of("instance")),
        "semantic": schema.encode_array(frame.semantic, schema.dtype_of("semantic")),
        "nir": schema.encode_array(frame.nir_reflectance, schema.dtype_of("nir")),
        "normal": schema.encode_array(frame.normal, schema.dtype_of("normal")),
        **_material_values(scene, frame),
        "K": [float(x) for x in np.asarray(frame.K, np.float64).reshape(9)],
        "T_world_cam": [float(x) for x in np.asarray(frame.T_world_cam, np.float64).reshape(16)],
    }
    for name, raw in raws.items():
        d = np.asarray(raw.depth)
        if d.shape != (h, w):
            raise ValueError(f"sample {index}: sensor {name} returned {d.shape}, expected {(h, w)}")
        _finite_nonneg(f"raw depth of {name}", d, index)
        row[schema.raw_column(name)] = schema.encode_array(d, schema.RAW_DTYPE)
        row.update(_aux_values(name, (models or {}).get(name), raw, h, w, index))
    return row


def sensors_json(sensors: dict) -> str:
    """The row's `sensors_json`: {raw column: the sensor's to_dict()} as compact, key-sorted JSON."""
    return json.dumps({schema.raw_column(n): s.to_dict() for n, s in sensors.items()},
                      sort_keys=True, separators=(",", ":"))


class SampleMaker:
    """Makes rows of one SampleSpec; holds one Renderer (kernels compiled once per process). `variant`: the
    Mitsuba variant of the Renderer it builds (`datagen.device.variant_of`; None: llvm_ad_rgb, or the scalar
    fallback); `renderer` replaces it (a `datagen.render_process.RemoteRenderer` in the render-process layout)."""

    def __init__(self, spec: SampleSpec, renderer=None, threads: int | None = None, variant: str | None = None):
        import scenes

        self.spec = spec
        self._generate = scenes.generate_from
        self.sensors = spec.sensor_objects()
        self.models = {name: s.model for name, s in self.sensors.items()}
        # fixed presets: one sensors_json for every row; a randomized one records each row's draw
        self.sensors_json = sensors_json(self.sensors)
        if renderer is None:
            from datagen.mitsuba.renderer import Renderer

            renderer = Renderer(variant=variant, threads=threads)
        self.renderer = renderer

    def scene(self, index: int):
        seeds = seeding.derive(self.spec.seed, index)
        return self._generate(self.spec.scene, seeds.scene, self.spec.scene_defaults, self.spec.config)

    def render(self, index: int):
        """(scene, frame) of sample `index`."""
        seeds = seeding.derive(self.spec.seed, index)
        scene = self._generate(self.spec.scene, seeds.scene, self.spec.scene_defaults, self.spec.config)
        frame = self.renderer.render(scene, camera=0, spp=self.spec.spp, denoise=self.spec.denoise, seed=seeds.render)
        return scene, frame

    def drawn_sensors(self, index: int) -> dict:
        """Sample `index`'s sensors: each randomized preset with its own parameter draw
        (`sensors.Sensor.drawn`, seeded by (seed, index, preset name)), the fixed ones as they are."""
        return {name: s.drawn(self.spec.seed, index) for name, s in self.sensors.items()}

    def render_passes(self, index: int, frame, drawn: dict) -> None:
        """Render the light-transport passes the sample's sensors ask for (`sensors.Sensor.passes`: a ToF's
        ambient light, ...) into `frame.passes`, seeded by the sample's render seed. A renderer without
        `render_passes` (a test double) leaves them out; the models then run without them."""
        requests = [req for s in drawn.values() for req in s.passes(frame)]
        render = getattr(self.renderer, "render_passes", None)
        if not requests or render is None:
            return
        frame.passes.update(render(frame, requests, seed=seeding.derive(self.spec.seed, index).render))

    def apply_sensors(self, index: int, frame, drawn: dict | None = None) -> dict:
        seeds = seeding.derive(self.spec.seed, index)
        drawn = self.drawn_sensors(index) if drawn is None else drawn
        return {name: sensor(frame, seeds.sensor_rng(name)) for name, sensor in drawn.items()}

    def make(self, index: int) -> dict:
        scene, frame = self.render(index)
        drawn = self.drawn_sensors(index)
        self.render_passes(index, frame, drawn)
        raws = self.apply_sensors(index, frame, drawn)
        row_json = self.sensors_json if drawn == self.sensors else sensors_json(drawn)
        return build_row(self.spec, index, scene, frame, raws, row_json, self.models)

    def make_with_retry(self, index: int) -> dict:
        """`make`, retried once; a second failure raises SampleError (no silent holes)."""
        try:
            return self.make(index)
        except Exception as first:  # noqa: BLE001 - any failure of the real pipeline gets one retry
            try:
                return self.make(index)
            except Exception as second:
                raise SampleError(index, f"{type(second).__name__}: {second} (first try: {first})") from second
