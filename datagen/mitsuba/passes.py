"""Sensor passes (`scenes.frame.SensorPass`): light-transport images a sensor model asks for, rendered
against the frame's loaded Mitsuba scene (`Renderer.render_passes`).

"ambient": the scene's own emitters in the sensor's band (`scenes.scene.Light.nir` at the pass's
wavelength; lights without it emit nothing there), without the sensor's illuminator. Per pixel of the
sensor's grid and pose: the ray through the pixel centre finds the surface point P (normal n, the
material's NIR reflectance rho, as the G-buffer does); the irradiance E(P) from every emitter is
estimated with shadow rays cast through the same scene, and the pixel's value is the Lambertian
radiance toward the sensor, L = rho E / pi (W m^-2 sr^-1 nm^-1):
- directional (the sun): E = E_sun max(0, n.w) V(P, w), one exact shadow ray toward it;
- area panel (sky in a window, lamps): spp points q uniform on the rectangle,
  E = L_e cos(theta_P) cos(theta_q) area / |q - P|^2 V(P, q), averaged (the panel emits along its +z);
- constant environment (sky, hall light): spp cosine-distributed directions, E = pi L_e x the share
  that escapes the scene;
- point: E = I cos(theta_P) / |q - P|^2 V(P, q).
This is the direct (one-bounce) part of the ambient light: light reflected between surfaces before it
reaches P is left out, which under a sun or a window is the smaller part (docs/tof.md, "Ambient light").
The geometry queries look through area-light panels, as the G-buffer does. Low spp serves: the image
only sets the ToF's shot noise. A sample's randomness comes from `seed` alone, so a pass is as
reproducible as the RGB image.
"""

from __future__ import annotations

import numpy as np

from datagen.mitsuba.raycaster import intersect
from scenes.frame import SensorPass
from scenes.geometry import camera_rays

SHADOW_EPS = 1e-4  # metres: shadow rays start this far off the surface (above float32 hit noise)
STREAM_AMBIENT = 0x414D42  # "AMB": the pass's random stream, apart from the render's sampler seed


def _visible(loaded, P: np.ndarray, w: np.ndarray, t_max: np.ndarray | None) -> np.ndarray:
    """True where the ray P + t w (unit w) meets nothing before t_max (None = to infinity)."""
    if len(P) == 0:
        return np.zeros(0, bool)
    g = intersect(loaded, P, w, coherent=False)
    if t_max is None:
        return ~g["hit"]
    return ~(g["hit"] & (g["range"] < t_max))


def _tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to each unit normal (Duff et al., JCGT 6(1), 2017, branchless)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    s = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, s


def render_ambient(loaded, scene, req: SensorPass, seed: int) -> np.ndarray:
    """The "ambient" pass of `req` (module docstring): float32 (height, width), 0 where no surface."""
    W, H = req.width, req.height
    out = np.zeros(H * W, np.float32)
    lights = [(light, light.nir_at(req.wavelength_nm)) for light in scene.lights]
    lights = [(light, v) for light, v in lights if v > 0]
    if not lights:
        return out.reshape(H, W)
    o, d = camera_rays(req.K_matrix, req.pose, W, H, req.distortion)
    g = intersect(loaded, o, d, coherent=True)
    idx = np.flatnonzero(g["hit"])
    if idx.size == 0:
        return out.reshape(H, W)
    n = np.asarray(g["normal"][idx], np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    P = o[None, :] + d[idx] * g["range"][idx, None]
    P_off = P + n * SHADOW_EPS
    rho = np.asarray(g["nir"][idx], np.float64)
    rng = np.random.default_rng([int(seed), STREAM_AMBIENT, int(req.wavelength_nm)])
    E = np.zeros(idx.size, np.float64)
    spp = int(req.spp)
    for light, value in lights:
        T = np.asarray(light.pose, np.float64)
        if light.kind == "directional":
            w = -T[:3, 2] / np.linalg.norm(T[:3, 2])  # toward the sun (the light travels along +z)
            cos = n @ w
            ok = np.flatnonzero(cos > 0)
            vis = _visible(loaded, P_off[ok], np.broadcast_to(w, (ok.size, 3)).copy(), None)
            E[ok] += value * cos[ok] * vis
        elif light.kind == "constant":
            t, s = _tangent_frame(n)
            for _ in range(spp):
                u1, u2 = rng.random(idx.size), rng.random(idx.size)
                r, phi = np.sqrt(u1), 2 * np.pi * u2
                w = (t * (r * np.cos(phi))[:, None] + s * (r * np.sin(phi))[:, None]
                     + n * np.sqrt(np.maximum(1 - u1, 0))[:, None])
                E += (np.pi * value / spp) * _visible(loaded, P_off, w, None)
        else:
            n_l = T[:3, 2] / np.linalg.norm(T[:3, 2])
            area = float(light.size[0]) * float(light.size[1])
            for _ in range(spp if light.kind == "area" else 1):
                if light.kind == "area":
                    uv = rng.uniform(-0.5, 0.5, (idx.size, 2)) * np.asarray(light.size, np.float64)[None, :]
                    q = T[:3, 3][None, :] + uv[:, :1] * T[:3, 0][None, :] + uv[:, 1:] * T[:3, 1][None, :]
                else:
                    q = np.broadcast_to(T[:3, 3], P.shape)
                w = q - P_off
                dist = np.linalg.norm(w, axis=1)
                w /= np.maximum(dist, 1e-12)[:, None]
                cos = np.einsum("ij,ij->i", n, w)
                if light.kind == "area":
                    cos_l = -(w @ n_l)
                    geom = cos * cos_l * area / np.maximum(dist * dist, 1e-12) / spp
                    ok = np.flatnonzero((cos > 0) & (cos_l > 0))
                else:
                    geom = cos / np.maximum(dist * dist, 1e-12)
                    ok = np.flatnonzero(cos > 0)
                vis = _visible(loaded, P_off[ok], w[ok], dist[ok] * (1 - 1e-6))
                E[ok] += value * geom[ok] * vis
    out[idx] = (rho * E / np.pi).astype(np.float32)
    return out.reshape(H, W)


PASSES = {"ambient": render_ambient}
