"""Model registry: `MODELS`, the name of every sensor model -> the `ModelSpec` its module declares.

It sits above the models (each declares `MODEL` in its own module, `sensors.base.ModelSpec`) and
below `sensors.sensor` and `sensors.presets`, which look models up here by name.
"""

from __future__ import annotations

from typing import Any

from sensors.base import ModelFn, ModelSpec
from sensors.errors import SensorConfigError
from sensors.holes import MODEL as HOLES
from sensors.lidar import MODEL as LIDAR
from sensors.mixed import MODEL as MIXED
from sensors.noise import MODEL as NOISE
from sensors.random_sparse import MODEL as RANDOM
from sensors.range import MODEL as RANGE
from sensors.sfm import MODEL as SFM
from sensors.tof import MODEL as TOF

MODELS: dict[str, ModelSpec] = {
    "tof": TOF,
    "mixed": MIXED,
    "lidar": LIDAR,
    "range": RANGE,
    "random": RANDOM,
    "holes": HOLES,
    "sfm": SFM,
    "noise": NOISE,
}


def model_spec(model: str) -> ModelSpec:
    try:
        return MODELS[model]
    except KeyError:
        raise SensorConfigError(f"unknown sensor model {model!r}; valid: {', '.join(sorted(MODELS))}") from None


def model_function(model: str) -> ModelFn:
    return model_spec(model).fn


def is_source_model(model: str) -> bool:
    return model_spec(model).source


def frame_passes(model: str, params: Any, frame: Any) -> tuple:
    """The `scenes.frame.SensorPass` requests model `model` with `params` reads on `frame` (often none)."""
    return tuple(model_spec(model).passes(params, frame))


def frame_reads(model: str, params: Any) -> tuple[str, ...]:
    """The `Frame` fields (of `sensors.base.FRAME_READS`) model `model` reads with `params`, beyond rgb, depth, K."""
    return tuple(model_spec(model).reads(params))
