"""Sensor passes (`scenes.frame.SensorPass`): light-transport images a sensor model asks for, rendered
against the frame's loaded Mitsuba scene (`Renderer.render_passes`).

"ambient": the scene's own emitters in the sensor's band (`scenes.scene.Light.nir` at the pass's
wavelength; lights without it emit nothing there), without the sensor's illuminator. Per sampled pixel of
the sensor's grid and pose (every `stride`-th, `SensorPass.sample_pixels`): the ray through the pixel
centre finds the surface point P and its normal n, as the G-buffer does; the irradiance E(P) from every
emitter is estimated with shadow rays cast through the same scene, and the pixel's value is E / pi, the
radiance a white Lambertian surface at P sends back (W m^-2 sr^-1 nm^-1; the sensor multiplies by the
reflectance it sees there):
- directional (the sun): E = E_sun max(0, n.w) V(P, w), one exact shadow ray toward it;
- area panel (sky in a window, lamps): spp points q uniform on the rectangle,
  E = L_e cos(theta_P) cos(theta_q) area / |q - P|^2 V(P, q), averaged (the panel emits along its +z);
- constant environment (sky, hall light): spp cosine-distributed directions, E = pi L_e x the share
  that escapes the scene;
- point: E = I cos(theta_P) / |q - P|^2 V(P, q).
This is the direct (one-bounce) part of the ambient light: light reflected between surfaces before it
reaches P is left out, which under a sun or a window is the smaller part (docs/tof.md, "Ambient light").
The primary rays look through area-light panels, as the G-buffer does; the shadow rays see the scene as
the path tracer's do (`_unoccluded`). Low spp and a stride serve: the image only sets the ToF's shot noise,
and irradiance varies slowly over a surface (a stride-2 pass misplaces it by at most a pixel at shadow and
object edges). A sample's randomness comes from `seed` alone, so a pass is as reproducible as the RGB image.

"multipath": the sensor's own illuminator (a point source at its centre O, unit in-band intensity)
reaching the surface point P after one other surface Q: spp cosine-distributed directions from P find Q
(the G-buffer's query: range, normal, NIR reflectance rho_Q), a shadow ray tests Q against O, and each
sample adds rho_Q cos(theta_Q) / |Q - O|^2 exp(i 2 pi f L / c), L = |O - Q| + |Q - P| + |P - O| (the
cosine sampling's pi cancels the Lambertian 1 / pi at Q), per modulation frequency, averaged: the
irradiance at P from that bounce, as a phasor. The sensor multiplies by its exposure, its falloff and
rho_P (sensors.tof_multipath). Lambertian bounces, two of them (O -> Q -> P): a glossy bounce and longer
paths are left out.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from datagen.mitsuba.raycaster import aligned_copy, intersect
from scenes.distortion import pixel_ray_grid
from scenes.frame import SensorPass

SHADOW_EPS = 1e-4  # metres: shadow rays start this far off the surface (above float32 hit noise)
STREAM_AMBIENT = 0x414D42  # "AMB": the pass's random stream, apart from the render's sampler seed
_SAMPLERS: dict[str, object] = {}


def _op(x: float):
    """A per-frame scalar as an opaque Dr.Jit value: a new light pose or radiance is data, not a new kernel."""
    return dr.opaque(mi.Float, float(x))


def _vec(v) -> mi.Vector3f:
    return mi.Vector3f(_op(v[0]), _op(v[1]), _op(v[2]))


def _array3(a: np.ndarray, cls):
    return cls(*(mi.Float(aligned_copy(a[:, k])) for k in range(3)))


def _unoccluded(mi_scene, P, w, t_max=None, active=True):
    """True where P + t w (unit w) meets nothing before t_max (None: to infinity): Mitsuba's any-hit
    `ray_test`, which sees the scene as the path tracer's shadow rays do (emitter panels and the
    circumscribed proxies of spheres and cylinders included, docs/mitsuba.md sec. 12)."""
    ray = mi.Ray3f(P, w)
    if t_max is not None:
        ray = mi.Ray3f(ray, t_max)
    return ~mi_scene.ray_test(ray, active)


def _irradiance(mi_scene, light, value: float, P, n, frame, sampler, spp: int):
    """E at every point from one emitter (module docstring), a Dr.Jit Float."""
    T = np.asarray(light.pose, np.float64)
    axis = T[:3, 2] / np.linalg.norm(T[:3, 2])
    if light.kind == "directional":
        w = _vec(-axis)  # toward the sun (the light travels along the pose's +z)
        cos = dr.dot(n, w)
        ok = cos > 0
        return dr.select(ok & _unoccluded(mi_scene, P, w, active=ok), _op(value) * cos, 0.0)
    E = dr.zeros(mi.Float, dr.width(P))
    if light.kind == "constant":
        for _ in range(spp):
            w = frame.to_world(mi.warp.square_to_cosine_hemisphere(sampler.next_2d()))
            E += dr.select(_unoccluded(mi_scene, P, w), _op(np.pi * value / spp), 0.0)
        return E
    k = spp if light.kind == "area" else 1
    centre, ax, ay = _vec(T[:3, 3]), _vec(T[:3, 0] * light.size[0]), _vec(T[:3, 1] * light.size[1])
    scale = _op(value * (light.size[0] * light.size[1] if light.kind == "area" else 1.0) / k)
    for _ in range(k):
        q = centre
        if light.kind == "area":
            u = sampler.next_2d()
            q = centre + ax * (u.x - 0.5) + ay * (u.y - 0.5)
        v = q - P
        dist2 = dr.squared_norm(v)
        dist = dr.sqrt(dist2)
        w = v / dist
        cos = dr.dot(n, w)
        g = cos / dist2
        ok = cos > 0
        if light.kind == "area":
            cos_l = -dr.dot(_vec(axis), w)
            g *= cos_l
            ok &= cos_l > 0
        vis = _unoccluded(mi_scene, P, w, dist * (1 - 1e-6), ok)
        E += dr.select(ok & vis, scale * g, 0.0)
    return E


def _surface_points(loaded, req: SensorPass, frame):
    """(flat indices into the pass image of the samples that see a surface, their world points, world
    normals) at the pass's sampled pixels: camera 0's G-buffer itself when the pass is camera 0's (same K,
    size, lens, pose), else the G-buffer's query cast from the sensor."""
    K, T = req.K_matrix, req.pose
    W, H = req.width, req.height
    rows, cols = req.sample_pixels()
    x, y = pixel_ray_grid(K, W, H, req.distortion)
    x = np.broadcast_to(x, (H, W))[np.ix_(rows, cols)].ravel()
    y = np.broadcast_to(y, (H, W))[np.ix_(rows, cols)].ravel()
    R = T[:3, :3]

    def to_world(a, b, c, t=(0.0, 0.0, 0.0)):
        # per component (a (N, 3) @ (3, 3) matmul is ~50x slower here: BLAS on thin arrays)
        return np.stack([R[k, 0] * a + R[k, 1] * b + R[k, 2] * c + t[k] for k in range(3)], 1)

    if (frame is not None and (W, H) == (frame.width, frame.height) and tuple(frame.distortion) == req.distortion
            and np.array_equal(K, frame.K) and np.array_equal(T, frame.T_world_cam)):
        z = frame.depth[np.ix_(rows, cols)].ravel().astype(np.float64)
        hit = np.flatnonzero(z > 0)
        z = z[hit]
        nc = frame.normal[np.ix_(rows, cols)].reshape(-1, 3)[hit].astype(np.float64)
        return hit, to_world(x[hit] * z, y[hit] * z, z, T[:3, 3]), to_world(nc[:, 0], nc[:, 1], nc[:, 2])
    d = to_world(x, y, np.ones_like(x))
    d /= np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)[:, None]
    o = T[:3, 3].copy()
    g = intersect(loaded, o, d, coherent=True)
    hit = np.flatnonzero(g["hit"])
    return hit, o[None, :] + d[hit] * g["range"][hit, None], np.asarray(g["normal"][hit], np.float64)


def render_ambient(loaded, scene, req: SensorPass, seed: int, frame=None) -> np.ndarray:
    """The "ambient" pass of `req` (module docstring): float32 `req.shape`, 0 where no surface. The
    surface points are the G-buffer's (`_surface_points`); the emitter sampling and shadow rays run in
    Dr.Jit (fused kernels per emitter sample), every per-frame value opaque, so frames compile nothing new."""
    shape = req.shape
    out = np.zeros(shape[0] * shape[1], np.float32)
    lights = [(light, light.nir_at(req.wavelength_nm)) for light in scene.lights]
    lights = [(light, v) for light, v in lights if v > 0]
    if not lights:
        return out.reshape(shape)
    if not loaded.jit:
        raise ValueError("the ambient pass needs a JIT variant (llvm_ad_rgb); the scalar_rgb fallback has none")
    hit, P, n = _surface_points(loaded, req, frame)
    if hit.size == 0:
        return out.reshape(shape)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    P += n * SHADOW_EPS
    Pj, nj = _array3(P, mi.Point3f), _array3(n, mi.Vector3f)
    frame = mi.Frame3f(nj)
    sampler = _SAMPLERS.get(loaded.variant)
    if sampler is None:
        sampler = _SAMPLERS[loaded.variant] = mi.load_dict({"type": "independent"})
    s32 = int(np.random.SeedSequence([int(seed), STREAM_AMBIENT, int(req.wavelength_nm)]).generate_state(1)[0])
    sampler.seed(dr.opaque(mi.UInt32, s32), hit.size)
    E = dr.zeros(mi.Float, hit.size)
    for light, value in lights:
        E += _irradiance(loaded.mi_scene, light, value, Pj, nj, frame, sampler, int(req.spp))
        dr.eval(E)
    out[hit] = (np.array(E, np.float64) / np.pi).astype(np.float32)
    return out.reshape(shape)


C_M_S = 299_792_458.0


def _tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to each unit normal (Duff et al., JCGT 6(1), 2017, branchless)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    s = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, s


def render_multipath(loaded, scene, req: SensorPass, seed: int, frame=None) -> np.ndarray:
    """The "multipath" pass of `req` (module docstring): float32 (2 K, rows, cols), the real and imaginary
    parts per frequency of `req.modulation_mhz`, 0 where no surface or no second bounce reaches it."""
    shape = req.shape
    K = len(req.modulation_mhz)
    out = np.zeros((2 * K, shape[0] * shape[1]), np.float32)
    if not loaded.jit:
        raise ValueError("the multipath pass needs a JIT variant (llvm_ad_rgb); the scalar_rgb fallback has none")
    hit, P, n = _surface_points(loaded, req, frame)
    if hit.size == 0:
        return out.reshape(2 * K, *shape)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    O = req.pose[:3, 3]
    back = np.sqrt(((P - O) ** 2).sum(1))  # |P - O|, the last leg
    P = P + n * SHADOW_EPS
    t, s = _tangent_frame(n)
    rng = np.random.default_rng([int(seed), STREAM_AMBIENT + 1])
    acc = np.zeros((K, hit.size), np.complex128)
    k_f = 2 * np.pi * np.asarray(req.modulation_mhz, np.float64)[:, None] * 1e6 / C_M_S
    for _ in range(int(req.spp)):
        u1, u2 = rng.random(hit.size), rng.random(hit.size)
        r, phi = np.sqrt(u1), 2 * np.pi * u2
        w = t * (r * np.cos(phi))[:, None] + s * (r * np.sin(phi))[:, None] + n * np.sqrt(1 - u1)[:, None]
        g = intersect(loaded, P, w, coherent=False)
        idx = np.flatnonzero(g["hit"])
        if idx.size == 0:
            continue
        q = P[idx] + w[idx] * g["range"][idx, None]
        v = O[None, :] - q
        dist = np.sqrt((v ** 2).sum(1))
        v /= dist[:, None]
        cos_q = (np.asarray(g["normal"][idx], np.float64) * v).sum(1)
        ok = np.flatnonzero(cos_q > 0)
        idx, q, v, dist, cos_q = idx[ok], q[ok], v[ok], dist[ok], cos_q[ok]
        q_off = q + v * SHADOW_EPS
        vis = np.array(_unoccluded(loaded.mi_scene, _array3(q_off, mi.Point3f), _array3(v, mi.Vector3f),
                                   mi.Float(aligned_copy(dist * (1 - 1e-4)))), bool)
        idx, dist, cos_q = idx[vis], dist[vis], cos_q[vis]
        weight = np.asarray(g["nir"][idx], np.float64) * cos_q / (dist * dist)
        length = dist + g["range"][idx] + back[idx]
        acc[:, idx] += weight[None, :] * np.exp(1j * k_f * length[None, :])
    acc /= int(req.spp)
    out[0::2, hit] = acc.real.astype(np.float32)
    out[1::2, hit] = acc.imag.astype(np.float32)
    return out.reshape(2 * K, *shape)


PASSES = {"ambient": render_ambient, "multipath": render_multipath}
