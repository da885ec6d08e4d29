"""The scene generators' emitters in the ToF bands (`scenes.scene.Light.nir`), from a config's `lights.nir`.

A generator's lights are drawn in its own visible units (radiance 1 = white at exposure 1). A ToF sees
them at 850 or 940 nm (`scenes.scene.NIR_BANDS_NM`) in physical units, so each light role of a config
gives its ToF-band spectral radiance per unit of the light's drawn visible luminance:

    lights.nir.<role>: [at 850 nm, at 940 nm]      # W/(m^2 sr nm) per visible unit (W/(m^2 nm) for a sun)

and the light's `nir` is that ratio times the luminance 0.2126 R + 0.7152 G + 0.0722 B of its drawn
radiance (Rec. 709 weights), so a brighter draw is brighter in the ToF band too and nothing new is
drawn. docs/tof.md ("Ambient light") gives every role's spectrum and source. A config without
`lights.nir` (datasets made before it) gives lights without `nir`: nothing emits in the ToF band.
"""

from __future__ import annotations

import math

from scenes.errors import SceneConfigError


def check_nir(cfg: dict, roles: tuple[str, ...], scene: str) -> None:
    """`lights.nir`, when present, must map exactly `roles` to [850 nm, 940 nm] pairs of finite values >= 0."""
    nir = cfg.get("lights", {}).get("nir")
    if nir is None:
        return
    if not isinstance(nir, dict) or set(nir) != set(roles):
        raise SceneConfigError(f"{scene}: config key 'lights.nir' must map {', '.join(roles)} to [850 nm, 940 nm] "
                               f"values, got {nir!r}")
    for role, v in nir.items():
        ok = isinstance(v, list | tuple) and len(v) == 2 and all(
            isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x >= 0 for x in v)
        if not ok:
            raise SceneConfigError(f"{scene}: config key 'lights.nir.{role}' must be [850 nm, 940 nm] values >= 0, "
                                   f"got {v!r}")


def nir_of(cfg: dict, role: str, radiance) -> tuple[float, ...]:
    """`Light.nir` of a light of `role` with visible `radiance` (module docstring); () without `lights.nir`."""
    nir = cfg.get("lights", {}).get("nir")
    if nir is None:
        return ()
    r, g, b = (float(x) for x in radiance)
    y = 0.2126 * r + 0.7152 * g + 0.0722 * b
    return tuple(float(k) * y for k in nir[role])
