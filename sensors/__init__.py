"""Sensor models: raw depth inputs from a rendered `scenes.frame.Frame`.

Geometry-dependent sensors (run at render time, need the frame's G-buffer / ray caster):
    tof     continuous-wave ToF camera: diffuse + specular amplitude, shot noise with ambient light
            (the renderer's ambient pass), phase wrapping and multi-frequency unwrapping, flying pixels,
            multipath, and the camera's invalidation chain with per-pixel reason bits (sensors.tof,
            tof_params, tof_geometry, tof_radiometry, tof_ambient, tof_phase, tof_filters; fitting a
            preset to captures: tof_calibrate with tof_capture and tof_noise_fit, `sensors
            calibrate-tof`; docs/tof.md)
    mixed   the paper's Logistic-Black "Mixed" pattern: low-res ToF reprojected into camera 0
    lidar   spinning LiDAR (HDL-64E / HDL-32E / VLP-16, every-k-th-ring subsets)
Image-space patterns (need only rgb, depth, instance, semantic, K; run at training time too):
    range, random, holes, sfm, noise (Gaussian + outliers)

API: `names()`, `get(name, **overrides) -> Sensor`, `Sensor(frame, rng) -> RawDepth`,
`Sensor.to_dict()` / `from_dict`, `parse_pattern(spec) -> Pattern`, `SensorConfigError`.
Layers, each importing only those below it: errors, base (RawDepth, ModelSpec, FRAME_READS) and
params; the models, each declaring its `MODEL`; registry (MODELS by name); sensor (`Sensor`, make,
from_dict); presets (YAML); grammar.
Nothing in this package imports a renderer (Mitsuba / Dr.Jit).
"""

from sensors.base import RawDepth
from sensors.errors import SensorConfigError
from sensors.grammar import Pattern, parse_pattern
from sensors.presets import get, names
from sensors.registry import MODELS
from sensors.sensor import Sensor, from_dict, make

__all__ = ["MODELS", "Pattern", "RawDepth", "Sensor", "SensorConfigError", "from_dict", "get", "make", "names",
           "parse_pattern"]
