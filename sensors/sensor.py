"""`Sensor`: a named model with its parameters, called on a frame; `make` and `from_dict` build one.

`Sensor` dispatches to the model function `sensors.registry` names, so it sits above the registry
(and the models under it); presets (`sensors.presets`) build on it. A randomized preset's `Sensor`
carries its `ParamSpace` and is called through `drawn(seed, index)` (`sensors.randomize`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensors.base import RawDepth
from sensors.errors import SensorConfigError
from sensors.params import build_params, params_to_dict
from sensors.randomize import ParamSpace, param_rng, split_params
from sensors.registry import frame_passes, frame_reads, is_source_model, model_function, model_spec


@dataclass(frozen=True)
class Sensor:
    """A named, parameterised sensor model (a preset from `configs/sensors/` or built by hand).

    name: preset name (becomes the shard column `raw_<name>`).
    model: model name in the registry ("tof", "lidar", "range", ...).
    params: the model's frozen parameter dataclass.
    """

    name: str
    model: str
    params: Any
    # a randomized preset's drawn keys (sensors.randomize); `params` then holds each at its low end
    space: ParamSpace | None = None

    @property
    def randomized(self) -> bool:
        return self.space is not None

    def drawn(self, seed: int, index: int) -> Sensor:
        """The sensor of sample `index` of a dataset with seed `seed`: a randomized preset's own draw
        (`sensors.randomize.param_rng`), a fixed preset itself."""
        if self.space is None:
            return self
        values = self.space.sample(param_rng(seed, index, self.name))
        return Sensor(self.name, self.model, build_params(type(self.params), values, f"sensor {self.name!r}",
                                                          base=self.params))

    def __call__(self, frame: Any, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
        if self.space is not None:
            raise SensorConfigError(f"sensor {self.name!r} is randomized: call it through .drawn(seed, index), "
                                    "which draws this sample's parameters")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"sensor {self.name!r}: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        return model_function(self.model)(frame, self.params, rng, depth=depth)

    def passes(self, frame: Any) -> tuple:
        """The light-transport passes (`scenes.frame.SensorPass`) this sensor reads on `frame`, which the
        renderer makes with the frame (`datagen.sample.SampleMaker`); a randomized preset is asked
        through its draw (`drawn`)."""
        if self.space is not None:
            raise SensorConfigError(f"sensor {self.name!r} is randomized: ask .drawn(seed, index) for its passes")
        return frame_passes(self.model, self.params, frame)

    @property
    def is_source(self) -> bool:
        """True for models that measure the scene themselves (ToF, LiDAR, Mixed) and need the
        frame's geometry; False for image-space models that act on a depth map."""
        return is_source_model(self.model)

    @property
    def reads(self) -> tuple[str, ...]:
        """The `Frame` fields this sensor reads beyond rgb, depth and K (`sensors.base.FRAME_READS`),
        so a loader decodes only what it needs and can name what a sample lacks. A randomized
        preset reads what any of its draws may read."""
        if self.space is None:
            return frame_reads(self.model, self.params)
        out = dict.fromkeys(frame_reads(self.model, self.params))
        for e in self.space.extremes():
            out.update(dict.fromkeys(frame_reads(self.model, dataclasses.replace(self.params, **e))))
        return tuple(out)

    def to_dict(self) -> dict:
        """{"model": str, "params": {...}} (+ "randomize": the drawn keys' ranges): JSON-able and
        exact (floats keep their repr), so `sensors.from_dict(s.to_dict())` rebuilds an equal sensor."""
        d = {"model": self.model, "params": params_to_dict(self.params)}
        if self.space is not None:
            d["randomize"] = self.space.to_dict()
        return d


def make(model: str, name: str | None = None, **params: Any) -> Sensor:
    """A sensor from a model name and parameters (defaults for the rest)."""
    spec = model_spec(model)
    return Sensor(name=name or model, model=model, params=build_params(spec.params, params, f"model {model!r}"))


def from_dict(d: dict, name: str = "") -> Sensor:
    """Inverse of `Sensor.to_dict()`."""
    if not isinstance(d, dict) or "model" not in d:
        raise SensorConfigError("sensor dict must have keys 'model' and 'params'")
    spec = model_spec(d["model"])
    where = f"sensor {name!r}" if name else f"model {d['model']!r}"
    rand = d.get("randomize") or {}
    space = None
    if rand:
        drawn = {k.strip() for key in rand for k in key.split(",")}
        fixed = {k: v for k, v in (d.get("params") or {}).items() if k not in drawn}
        base, space = split_params(spec.params, {**fixed, **rand}, where)
        params = build_params(spec.params, base, where)
    else:
        params = build_params(spec.params, d.get("params"), where)
    return Sensor(name=name or d["model"], model=d["model"], params=params, space=space)
