"""Exact analytic ray caster and Frame builder for sensor tests (no renderer, no Mitsuba).

Scenes are lists of planes (infinite or rectangular) and boxes (axis-aligned or posed by a
rotation), each with an NIR reflectance, instance id, semantic class and RGB albedo. Intersections
are closed-form in numpy (ray-plane, slab method for boxes), so tests know the exact answer.
`make_frame` renders a `scenes.frame.Frame` (G-buffer + a simple Lambert-shaded RGB with optional
checker texture) from that geometry, with `raycaster` set so sensors can cast new rays.
`street_scene` and `warehouse_scene` build the calibration / benchmark scenes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenes.frame import Frame, RayHits

EPS = 1e-7


@dataclass
class Plane:
    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    nir: float = 0.5
    instance: int = 1
    semantic: int = 1
    albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)
    checker: float = 0.0  # checker square size in metres (0 = plain)
    # optional finite extent: axes u, v (unit, in-plane) and half sizes
    u_axis: tuple[float, float, float] | None = None
    v_axis: tuple[float, float, float] | None = None
    half_u: float = np.inf
    half_v: float = np.inf

    def intersect(self, o: np.ndarray, d: np.ndarray):
        n = np.asarray(self.normal, np.float64)
        n = n / np.linalg.norm(n)
        p0 = np.asarray(self.point, np.float64)
        dn = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((p0 - o) @ n) / dn
        t = np.where((np.abs(dn) > 1e-12) & (t > EPS), t, np.inf)
        if self.u_axis is not None:
            x = o + d * np.where(np.isfinite(t), t, 0)[:, None] - p0
            inside = (np.abs(x @ np.asarray(self.u_axis)) <= self.half_u) & (np.abs(x @ np.asarray(self.v_axis))
                                                                            <= self.half_v)
            t = np.where(inside, t, np.inf)
        normal = np.broadcast_to(n, d.shape)
        return t, normal


@dataclass
class Box:
    center: tuple[float, float, float]
    size: tuple[float, float, float]  # full edge lengths
    nir: float = 0.5
    instance: int = 2
    semantic: int = 2
    albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)
    checker: float = 0.0
    rotation: np.ndarray | None = None  # 3x3 R_world_box

    def intersect(self, o: np.ndarray, d: np.ndarray):
        R = np.eye(3) if self.rotation is None else np.asarray(self.rotation, np.float64)
        c = np.asarray(self.center, np.float64)
        h = 0.5 * np.asarray(self.size, np.float64)
        ol = (o - c) @ R
        dl = d @ R
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dl
            t1 = (-h - ol) * inv
            t2 = (h - ol) * inv
        tlo = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf)
        thi = np.nan_to_num(np.maximum(t1, t2), nan=np.inf)
        tmin = tlo.max(axis=1)
        tmax = thi.min(axis=1)
        axis = tlo.argmax(axis=1)
        hit = (tmax >= tmin) & (tmax > EPS)
        outside = tmin > EPS
        t = np.where(hit, np.where(outside, tmin, tmax), np.inf)
        axis = np.where(outside, axis, thi.argmin(axis=1))
        nl = np.zeros_like(dl)
        rows = np.arange(len(dl))
        nl[rows, axis] = -np.sign(dl[rows, axis])
        return t, nl @ R.T


class AnalyticRayCaster:
    """Implements `scenes.frame.RayCaster` exactly over a list of `Plane` / `Box` objects."""

    def __init__(self, objects):
        self.objects = list(objects)
        self.rays_cast = 0

    def _trace(self, origins, directions):
        # row-major copies: callers may pass column-major directions or a stride-0 origin (the ToF does),
        # on which the (N, 3) @ (3, 3) products below take numpy's slow non-BLAS path
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        d = np.ascontiguousarray(directions, np.float64).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        o = np.ascontiguousarray(np.broadcast_to(o, d.shape))
        n = len(d)
        best = np.full(n, np.inf)
        which = np.full(n, -1)
        normal = np.zeros((n, 3))
        for k, obj in enumerate(self.objects):
            t, nrm = obj.intersect(o, d)
            closer = t < best
            best = np.where(closer, t, best)
            which = np.where(closer, k, which)
            normal = np.where(closer[:, None], nrm, normal)
        self.rays_cast += n
        return o, d, best, which, normal

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        o, d, t, which, normal = self._trace(origins, directions)
        hit = np.isfinite(t)
        # face the ray origin
        flip = (normal * d).sum(axis=1) > 0
        normal = np.where(flip[:, None], -normal, normal)
        normal[~hit] = 0
        lut_nir = np.array([ob.nir for ob in self.objects] + [0.0], np.float32)
        lut_inst = np.array([ob.instance for ob in self.objects] + [0], np.int32)
        lut_sem = np.array([ob.semantic for ob in self.objects] + [0], np.int32)
        w = np.where(hit, which, len(self.objects))
        return RayHits(range=np.where(hit, t, 0).astype(np.float32), hit=hit, instance=lut_inst[w],
                       semantic=lut_sem[w], normal=normal.astype(np.float32), nir_reflectance=lut_nir[w])

    def shade(self, origins, directions):
        """Lambert-shaded linear RGB of the first hit (headlight + ambient) with checker textures."""
        o, d, t, which, normal = self._trace(origins, directions)
        hit = np.isfinite(t)
        cos = np.abs((normal * d).sum(axis=1))
        rgb = np.zeros((len(d), 3))
        p = o + d * np.where(hit, t, 0)[:, None]
        for k, ob in enumerate(self.objects):
            m = which == k
            if not m.any():
                continue
            alb = np.broadcast_to(np.asarray(ob.albedo, np.float64), (int(m.sum()), 3)).copy()
            if ob.checker > 0:
                q = np.floor(p[m] / ob.checker).sum(axis=1).astype(np.int64) % 2
                alb = alb * np.where(q == 0, 1.0, 0.25)[:, None]
            rgb[m] = alb * (0.25 + 0.75 * cos[m, None])
        return rgb


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam (OpenCV: x right, y down, z forward) for a camera at `eye` looking at `target`."""
    eye = np.asarray(eye, np.float64)
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, np.float64))
    if np.linalg.norm(x) < 1e-9:  # looking along `up`: pick any x
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def make_K(width: int, height: int, fx: float, fy: float | None = None, cx=None, cy=None) -> np.ndarray:
    return np.array([[fx, 0, width / 2 if cx is None else cx], [0, fx if fy is None else fy,
                                                                 height / 2 if cy is None else cy], [0, 0, 1]], float)


def make_frame(objects, K, width, height, T_world_cam, rig=None) -> Frame:
    """Render the exact G-buffer (planar depth, camera-frame normals, ids, NIR) and a shaded RGB."""
    caster = AnalyticRayCaster(objects)
    u = np.arange(width) + 0.5
    v = np.arange(height) + 0.5
    uu, vv = np.meshgrid(u, v)
    dc = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1).reshape(-1, 3)
    Rwc = T_world_cam[:3, :3]
    dw = dc @ Rwc.T
    o = np.broadcast_to(T_world_cam[:3, 3], dw.shape)
    hits = caster.cast(o, dw)
    norm = np.linalg.norm(dc, axis=1)
    depth = np.where(hits.hit, hits.range / norm, 0).astype(np.float32).reshape(height, width)
    normal_cam = (hits.normal.astype(np.float64) @ Rwc).astype(np.float32).reshape(height, width, 3)
    lin = caster.shade(o, dw)
    srgb = np.clip(lin, 0, 1) ** (1 / 2.2)
    rgb = (srgb * 255 + 0.5).astype(np.uint8).reshape(height, width, 3)
    caster.rays_cast = 0
    return Frame(rgb=rgb, depth=depth, normal=normal_cam, instance=hits.instance.reshape(height, width),
                 semantic=hits.semantic.reshape(height, width),
                 nir_reflectance=hits.nir_reflectance.reshape(height, width), K=np.asarray(K, float),
                 T_world_cam=np.asarray(T_world_cam, float), raycaster=caster, rig=dict(rig or {}))


def warehouse_scene(width=640, height=480, fx=None):
    """Top-down ToF-like view at 1.8 m over a floor with a black mailer box (NIR 0.03) and a cardboard
    box (NIR 0.6) 1.5 m from the camera, plus a grey tote. Returns (objects, K, T_world_cam)."""
    fx = fx if fx is not None else 0.5 * width / np.tan(np.radians(35))
    objects = [
        Plane((0, 0, 0), (0, 0, 1), nir=0.35, instance=1, semantic=1, albedo=(0.4, 0.4, 0.38), checker=0.1),
        Box((-0.35, 0.0, 0.15), (0.4, 0.3, 0.3), nir=0.03, instance=2, semantic=3, albedo=(0.02, 0.02, 0.025)),
        Box((0.35, 0.0, 0.15), (0.4, 0.3, 0.3), nir=0.6, instance=3, semantic=4, albedo=(0.55, 0.4, 0.25)),
        Box((0.0, 0.5, 0.1), (0.5, 0.25, 0.2), nir=0.45, instance=4, semantic=5, albedo=(0.2, 0.3, 0.6)),
    ]
    T = look_at((0, 0, 1.8), (0, 0, 0), up=(0, 1, 0))
    return objects, make_K(width, height, fx), T


def street_scene(width=1216, height=352, fx=721.5, seed=0):
    """KITTI-like street: camera 1.65 m above a road, facades 6 m to each side, parked cars as boxes,
    a far wall. Camera 0 looks along +x. Returns (objects, K, T_world_cam)."""
    rng = np.random.default_rng(seed)
    objects = [
        Plane((0, 0, 0), (0, 0, 1), nir=0.2, instance=1, semantic=1, albedo=(0.3, 0.3, 0.3)),
        Plane((0, 7.0, 0), (0, -1, 0), nir=0.4, instance=2, semantic=2, albedo=(0.6, 0.5, 0.4)),
        Plane((0, -7.0, 0), (0, 1, 0), nir=0.4, instance=3, semantic=2, albedo=(0.5, 0.5, 0.5)),
        Plane((80.0, 0, 0), (-1, 0, 0), nir=0.3, instance=4, semantic=2, albedo=(0.4, 0.4, 0.5)),
    ]
    inst = 5
    for side in (-1, 1):
        x = 4.0 + rng.uniform(0, 4)
        while x < 60:
            objects.append(Box((x, side * 4.2, 0.75), (4.2, 1.8, 1.5), nir=float(rng.uniform(0.1, 0.7)),
                               instance=inst, semantic=6, albedo=tuple(rng.uniform(0.05, 0.8, 3))))
            inst += 1
            x += 4.2 + rng.uniform(1.5, 8.0)
    cx, cy = 609.6 - (1242 - width) / 2, 172.9 - (375 - height)  # KITTI P2, bottom crop
    T = look_at((0, 0, 1.65), (10, 0, 1.65))
    return objects, make_K(width, height, fx, fx, cx, cy), T
