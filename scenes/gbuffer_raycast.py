"""A `RayCaster` over one view's G-buffer: casts new rays against the 2.5-D surface camera 0 saw.

At training time a shard sample has no scene, only camera 0's exact depth, normals, NIR reflectance
and labels. Sensors that cast their own rays (a ToF with a baseline or its own grid, as the Mixed
pattern; a LiDAR) can still run on it: every valid pixel is a surface sample P (its pixel centre
back-projected to its planar depth), and a ray from origin o sees the nearest sample along it.

Model (forward splatting into the ray bundle's own image): for the rays that share an origin o, a
virtual pinhole at o looks along their mean direction a; samples and rays are both mapped to that
pinhole's tangent plane, q = ((v . e1) / (v . a), (v . e2) / (v . a)) with v = P - o (or the ray
direction). The plane is cut into cells of camera 0's angular pixel size (1 / f_x), each cell keeps
its nearest sample (a min z-buffer on the range |v|), and a ray takes the sample of the cell it
falls in. Cells no sample landed in (the bundle is finer than camera 0 there) take their nearest
8-neighbour, so a ray grid finer than camera 0 sees no artificial holes. A ray misses when its
cell and all its neighbours are empty, or when it points more than ~84 deg off the bundle axis.

What this cannot know: surfaces camera 0 did not see. From o they would only ever appear where
camera 0's view is occluded; reprojected back into camera 0 by a z-buffer such returns lie behind
the visible surface and lose, so a ToF or LiDAR projected into camera 0 is affected only at the
rim of disocclusions, where a real sensor would see the hidden surface and this caster sees a miss
or the nearer surface. Range is where the ray meets the winning sample's tangent plane (exact on
planar surfaces), or |P - o| where that plane is grazing or lies more than two pixel footprints
away (an edge): the error is then below about one camera-0 pixel footprint at that depth.
"""

from __future__ import annotations

import numpy as np

from scenes.frame import RayHits
from scenes.geometry import pixel_xy, rotate, transform

_MIN_AXIS_COS = 0.1  # rays beyond ~84 deg off the bundle axis leave the tangent plane: misses
_MAX_CELLS = 16  # the virtual image has at most this many times camera 0's pixel count


class GBufferRayCaster:
    """Rays against the surface samples of one view (module docstring).

    depth: (H, W) planar metres, 0 = no sample. normal: (H, W, 3) camera-frame unit normals.
    nir_reflectance: (H, W). instance, semantic: (H, W) int32 or None (then 0). K: 3x3 intrinsics.
    T_world_cam: 4x4 camera -> world (rays are cast in world coordinates, as every RayCaster's).
    roughness, metallic: (H, W) material maps or None; the hits carry the winning sample's values
    (`RayHits.roughness` / `.metallic`, None when not given), so a ToF's specular term runs on them.
    """

    def __init__(self, depth: np.ndarray, normal: np.ndarray, nir_reflectance: np.ndarray, K: np.ndarray,
                 T_world_cam: np.ndarray, instance: np.ndarray | None = None, semantic: np.ndarray | None = None,
                 roughness: np.ndarray | None = None, metallic: np.ndarray | None = None):
        depth = np.asarray(depth, np.float32)
        h, w = depth.shape
        if np.shape(normal) != (h, w, 3) or np.shape(nir_reflectance) != (h, w):
            raise ValueError(f"normal must be ({h}, {w}, 3) and nir_reflectance ({h}, {w}), got "
                             f"{np.shape(normal)} and {np.shape(nir_reflectance)}")
        T = np.asarray(T_world_cam, np.float64)
        valid = np.flatnonzero(depth.reshape(-1) > 0)
        x, y = (np.broadcast_to(c, (h, w)).reshape(-1)[valid] for c in pixel_xy(np.asarray(K, np.float64), w, h))
        z = depth.reshape(-1)[valid].astype(np.float64)
        pts_cam = np.stack([x * z, y * z, z], axis=1)
        nrm = np.asarray(normal, np.float64).reshape(-1, 3)[valid]
        identity = np.array_equal(T, np.eye(4))  # the trainer's samples: camera 0 is the world
        self._pts = pts_cam if identity else transform(T, pts_cam)
        self._nrm = nrm if identity else rotate(T, nrm)
        self._nir = np.asarray(nir_reflectance, np.float32).reshape(-1)[valid]
        zeros = np.zeros(len(valid), np.int32)
        self._inst = np.asarray(instance, np.int32).reshape(-1)[valid] if instance is not None else zeros
        self._sem = np.asarray(semantic, np.int32).reshape(-1)[valid] if semantic is not None else zeros
        for name, a in (("roughness", roughness), ("metallic", metallic)):
            if a is not None and np.shape(a) != (h, w):
                raise ValueError(f"{name} must be ({h}, {w}), got {np.shape(a)}")
        self._rough = None if roughness is None else np.asarray(roughness, np.float32).reshape(-1)[valid]
        self._metal = None if metallic is None else np.asarray(metallic, np.float32).reshape(-1)[valid]
        self._cell = 1.0 / float(np.asarray(K)[0, 0])  # camera 0's angular pixel size (tangent units)
        self._max_cells = _MAX_CELLS * h * w

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        n = len(d)
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        win = np.full(n, -1, np.int64)  # winning surface sample per ray
        rng = np.zeros(n, np.float32)
        if n and (o == o[0]).all():  # one sensor pose: one bundle (np.unique would sort every ray)
            win[:], rng[:] = self._cast_bundle(o[0], d)
        else:
            keys, inverse = np.unique(o, axis=0, return_inverse=True)
            for g, origin in enumerate(keys):
                sel = np.flatnonzero(inverse.reshape(-1) == g)
                win[sel], rng[sel] = self._cast_bundle(origin, d[sel])
        hit = win >= 0
        k = np.where(hit, win, 0)
        normal = np.where(hit[:, None], self._nrm[k] if len(self._nrm) else 0.0, 0.0)
        if len(self._pts):
            # intersect the ray with the winning sample's tangent plane: exact on planar surfaces;
            # kept only where it stays within a pixel footprint of the sample (not grazing, no edge)
            nd = (normal * d).sum(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                t_plane = ((self._pts[k] - o) * normal).sum(axis=1) / nd
            near = hit & (np.abs(nd) > 0.05) & (np.abs(t_plane - rng) < 2.0 * self._cell * rng)
            rng = np.where(near, t_plane, rng).astype(np.float32)
        flip = (normal * d).sum(axis=1) > 0  # face the ray origin, as RayHits promises
        normal[flip] *= -1.0
        take = (lambda a: np.where(hit, a[k], 0)) if len(self._pts) else (lambda a: np.zeros(n, a.dtype))
        opt = (lambda a: None if a is None else take(a).astype(np.float32))
        return RayHits(range=np.where(hit, rng, 0).astype(np.float32), hit=hit,
                       instance=take(self._inst).astype(np.int32), semantic=take(self._sem).astype(np.int32),
                       normal=normal.astype(np.float32), nir_reflectance=take(self._nir).astype(np.float32),
                       roughness=opt(self._rough), metallic=opt(self._metal))

    def _cast_bundle(self, origin: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Winning sample index (-1 = miss) and range for rays `d` (unit) from one origin."""
        n = len(d)
        miss = (np.full(n, -1, np.int64), np.zeros(n, np.float32))
        if len(self._pts) == 0 or n == 0:
            return miss
        a = d.mean(axis=0)
        if np.linalg.norm(a) < 1e-9:
            a = d[0]
        a = a / np.linalg.norm(a)
        e1 = np.cross(a, [0.0, 1.0, 0.0] if abs(a[1]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        v = self._pts - origin
        along = v @ a
        front = along > 1e-6
        # tangent-plane coordinates per component: 1-D reductions are several times faster than
        # axis-0 reductions over (N, 2) stacks
        with np.errstate(divide="ignore", invalid="ignore"):
            qpx, qpy = (v @ e1) / along, (v @ e2) / along
        ray_along = d @ a
        ray_ok = ray_along > _MIN_AXIS_COS
        ra = np.where(ray_ok, ray_along, 1.0)
        qrx, qry = (d @ e1) / ra, (d @ e2) / ra
        if not ray_ok.any() or not front.any():
            return miss
        fx, fy, rx, ry = qpx[front], qpy[front], qrx[ray_ok], qry[ray_ok]
        lo = np.array([max(rx.min(), fx.min()), max(ry.min(), fy.min())]) - 2 * self._cell
        hi = np.array([min(rx.max(), fx.max()), min(ry.max(), fy.max())]) + 2 * self._cell
        if np.any(hi <= lo):
            return miss
        cell = self._cell
        gw, gh = (int(np.ceil(x)) for x in (hi - lo) / cell)
        if gw * gh > self._max_cells:  # a very wide bundle: coarser cells keep the image bounded
            cell *= float(np.sqrt(gw * gh / self._max_cells))
            gw, gh = (int(np.ceil(x)) for x in (hi - lo) / cell)
        gw, gh = max(gw, 1), max(gh, 1)
        cpx, cpy = np.floor((qpx - lo[0]) / cell), np.floor((qpy - lo[1]) / cell)
        inside = front & (cpx >= 0) & (cpx < gw) & (cpy >= 0) & (cpy < gh)
        idx = np.flatnonzero(inside)
        vi = v[idx]
        dist = np.sqrt(vi[:, 0] * vi[:, 0] + vi[:, 1] * vi[:, 1] + vi[:, 2] * vi[:, 2])
        flat = cpy[idx].astype(np.int64) * gw + cpx[idx].astype(np.int64)
        # nearest sample per cell: one sort of (cell, range) packed into a uint64, the range as its
        # float32 bit pattern (monotonic for non-negative floats; a tie within float32 resolution,
        # < 1e-7 relative, goes to the earlier pixel), then each cell's first entry
        key = (flat.astype(np.uint64) << np.uint64(32)) | dist.astype(np.float32).view(np.uint32).astype(np.uint64)
        order = np.argsort(key, kind="stable")
        flat_s = flat[order]
        first = np.ones(len(order), bool)
        first[1:] = flat_s[1:] != flat_s[:-1]
        best = np.full(gw * gh, np.inf)
        owner = np.full(gw * gh, -1, np.int64)
        best[flat_s[first]] = dist[order[first]]
        owner[flat_s[first]] = idx[order[first]]
        best, owner = _fill_empty(best.reshape(gh, gw), owner.reshape(gh, gw))
        crx, cry = np.floor((qrx - lo[0]) / cell), np.floor((qry - lo[1]) / cell)
        r_in = ray_ok & (crx >= 0) & (crx < gw) & (cry >= 0) & (cry < gh)
        win, rng = miss
        j = np.flatnonzero(r_in)
        cy, cx = cry[j].astype(np.int64), crx[j].astype(np.int64)
        win[j] = owner[cy, cx]
        rng[j] = np.where(owner[cy, cx] >= 0, best[cy, cx], 0).astype(np.float32)
        return win, rng


def _fill_empty(best: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give each empty cell the nearest (smallest-range) sample among its 8 neighbours."""
    empty = owner < 0
    if not empty.any():
        return best, owner
    h, w = best.shape
    pad_b = np.pad(best, 1, constant_values=np.inf)
    pad_o = np.pad(owner, 1, constant_values=-1)
    nb_best = best.copy()
    nb_owner = owner.copy()
    nb_best[empty] = np.inf
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == 0 and dx == 0:
                continue
            b = pad_b[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            better = empty & (b < nb_best)
            nb_best[better] = b[better]
            nb_owner[better] = pad_o[1 + dy:1 + dy + h, 1 + dx:1 + dx + w][better]
    return nb_best, nb_owner
