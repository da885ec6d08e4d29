"""The pooled emitters of a `LoadedScene`: their Mitsuba dicts, writing a `scenes.Light`, parking.

area -> an emitting `rectangle` (emits along its +z, scaled to the light's size); point; constant ->
`constant` environment; directional -> `directional` along the pose's +z. Unused emitters are black
with sampling weight 0, so they take no emitter samples (verified: identical image to a scene
without them); a parked area panel also moves 10 km below the origin.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mitsuba as mi
import numpy as np

from datagen.mitsuba.constants import PARK_POINT, PARK_SIZE
from scenes.scene import Light

if TYPE_CHECKING:
    from datagen.mitsuba.loaded import LoadedScene


def _rigid_scale(T: np.ndarray, sx: float, sy: float, sz: float) -> np.ndarray:
    return T @ np.diag([sx, sy, sz, 1.0])


def emitter_dict(kind: str, park_transform) -> dict:
    """Mitsuba dict of one pooled emitter of `kind` (area panels start at `park_transform`)."""
    if kind == "area":
        return {"type": "rectangle", "to_world": park_transform,
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}}
    if kind == "point":
        return {"type": "point", "position": [0.0, 0.0, 0.0], "intensity": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
    if kind == "constant":
        return {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
    return {"type": "directional", "to_world": mi.ScalarTransform4f(),
            "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}


def write_light(loaded: LoadedScene, name: str, light: Light) -> None:
    """Write `light` into emitter `name` of `loaded` (its kind's pooled emitter)."""
    rad = [float(x) for x in light.radiance]
    if not all(np.isfinite(rad)) or min(rad) < 0:
        raise ValueError(f"light {name}: radiance must be finite and >= 0, got {rad}")
    weight = float(light.weight)
    if not (np.isfinite(weight) and weight > 0):
        raise ValueError(f"light {name}: sampling weight must be finite and > 0, got {light.weight}")
    T = np.asarray(light.pose, np.float64)
    P = loaded.params
    if light.kind == "area":
        sx, sy = float(light.size[0]), float(light.size[1])
        if not (sx > 0 and sy > 0):
            raise ValueError(f"area light {name}: size must be positive, got {light.size}")
        loaded._set_transform(name + ".to_world", _rigid_scale(T, sx / 2, sy / 2, 1.0))
        P[name + ".emitter.radiance.value"] = mi.Color3f(*rad)
        P[name + ".emitter.sampling_weight"] = weight
    elif light.kind == "point":
        P[name + ".position"] = mi.Point3f(*[float(x) for x in T[:3, 3]])
        P[name + ".intensity.value"] = mi.Color3f(*rad)
        P[name + ".sampling_weight"] = weight
    elif light.kind == "constant":
        P[name + ".radiance.value"] = mi.Color3f(*rad)
        P[name + ".sampling_weight"] = weight
    else:
        R = T.copy()
        R[:3, 3] = 0.0
        loaded._set_transform(name + ".to_world", R)
        P[name + ".irradiance.value"] = mi.Color3f(*rad)
        P[name + ".sampling_weight"] = weight


def park_light(loaded: LoadedScene, name: str, kind: str) -> None:
    """An unused emitter: black, never sampled (sampling weight 0), panel moved out of the way."""
    P = loaded.params
    black = mi.Color3f(0.0, 0.0, 0.0)
    if kind == "area":
        park = np.eye(4)
        park[:3, 3] = PARK_POINT
        loaded._set_transform(name + ".to_world", _rigid_scale(park, PARK_SIZE, PARK_SIZE, 1.0))
        P[name + ".emitter.radiance.value"] = black
        P[name + ".emitter.sampling_weight"] = 0.0
        return
    P[name + {"point": ".intensity.value", "constant": ".radiance.value"}.get(kind, ".irradiance.value")] = black
    P[name + ".sampling_weight"] = 0.0
