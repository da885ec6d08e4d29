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
from scenes.geometry import nearest_per_pixel, pixel_xy, rotate, transform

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
        nflat = np.asarray(normal).reshape(-1, 3)
        # per-component rows: float64 points for the origin subtraction, float32 after it, so every
        # pass of a cast reads contiguous float32 memory (a position error below 1e-7 of the range)
        self._pts = [x * z, y * z, z]
        self._nrm = [nflat[:, i][valid].astype(np.float32) for i in range(3)]
        if not np.array_equal(T, np.eye(4)):  # the trainer's samples have camera 0 as the world
            pts = transform(T, np.stack(self._pts, axis=1))
            nrm = rotate(T, np.stack(self._nrm, axis=1).astype(np.float64))
            self._pts = [np.ascontiguousarray(pts[:, i]) for i in range(3)]
            self._nrm = [np.ascontiguousarray(nrm[:, i], dtype=np.float32) for i in range(3)]
        for name, a in (("roughness", roughness), ("metallic", metallic)):
            if a is not None and np.shape(a) != (h, w):
                raise ValueError(f"{name} must be ({h}, {w}), got {np.shape(a)}")

        def per_sample(a, dtype):
            # the samples' values and one 0 behind them: a miss (winner -1) reads that 0, no mask pass
            return None if a is None else np.append(np.asarray(a, dtype).reshape(-1)[valid], dtype(0))

        self._n = len(valid)
        self._nrm = [np.append(c, np.float32(0)) for c in self._nrm]
        self._nir = per_sample(nir_reflectance, np.float32)
        zeros = np.zeros(len(valid) + 1, np.int32)
        self._inst = zeros if instance is None else per_sample(instance, np.int32)
        self._sem = zeros if semantic is None else per_sample(semantic, np.int32)
        self._rough = per_sample(roughness, np.float32)
        self._metal = per_sample(metallic, np.float32)
        self._cell = 1.0 / float(np.asarray(K)[0, 0])  # camera 0's angular pixel size (tangent units)
        self._max_cells = _MAX_CELLS * h * w

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        n = len(d)
        # (3, n) float32 unit directions, per component (linalg.norm's sum of squares, in its order)
        comp = [d[:, i] for i in range(3)]
        nrm = comp[0] * comp[0]
        nrm += comp[1] * comp[1]
        nrm += comp[2] * comp[2]
        np.sqrt(nrm, out=nrm)
        np.maximum(nrm, 1e-300, out=nrm)
        d = np.empty((3, n), np.float32)
        for i in range(3):
            np.divide(comp[i], nrm, out=d[i], casting="same_kind")
        win = np.full(n, -1, np.int64)  # winning surface sample per ray
        rng = np.zeros(n, np.float32)
        one = n and (o == o[0]).all()  # one sensor pose: one bundle (np.unique would sort every ray)
        if one:
            win[:], rng[:] = self._cast_bundle(o[0], d)
        else:
            keys, inverse = np.unique(o, axis=0, return_inverse=True)
            for g, origin in enumerate(keys):
                sel = np.flatnonzero(inverse.reshape(-1) == g)
                win[sel], rng[sel] = self._cast_bundle(origin, d[:, sel])
        hit = win >= 0
        normal = np.stack([c[win] for c in self._nrm])  # (3, n), 0 on misses (the sentinel)
        if self._n:
            # intersect the ray with the winning sample's tangent plane: exact on planar surfaces;
            # kept only where it stays within a pixel footprint of the sample (not grazing, no edge)
            nd = normal[0] * d[0] + normal[1] * d[1] + normal[2] * d[2]
            oo = o[:1].T if one else o.T
            rel = [(c[win] - oo[i]).astype(np.float32) for i, c in enumerate(self._pts)]
            with np.errstate(divide="ignore", invalid="ignore"):
                t_plane = (rel[0] * normal[0] + rel[1] * normal[1] + rel[2] * normal[2]) / nd
            near = hit & (np.abs(nd) > 0.05) & (np.abs(t_plane - rng) < 2.0 * self._cell * rng)
            rng = np.where(near, t_plane, rng)
            normal *= np.where(nd > 0, np.float32(-1), np.float32(1))  # face the ray origin, as RayHits promises
        # normal as a (n, 3) view of its (3, n) rows, the layout the ToF's own ray buffers use
        return RayHits(range=np.where(hit, rng, 0).astype(np.float32), hit=hit,
                       instance=self._inst[win], semantic=self._sem[win], normal=normal.T,
                       nir_reflectance=self._nir[win],
                       roughness=None if self._rough is None else self._rough[win],
                       metallic=None if self._metal is None else self._metal[win])

    def _cast_bundle(self, origin: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Winning sample index (-1 = miss) and range for rays `d` ((3, n) float32 unit) from one origin."""
        n = d.shape[1]
        miss = (np.full(n, -1, np.int64), np.zeros(n, np.float32))
        if self._n == 0 or n == 0:
            return miss
        a = d.astype(np.float64).mean(axis=1)
        if np.linalg.norm(a) < 1e-9:
            a = d[:, 0].astype(np.float64)
        a = a / np.linalg.norm(a)
        e1 = np.cross(a, [0.0, 1.0, 0.0] if abs(a[1]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        E = np.stack([e1, np.cross(a, e1), a]).astype(np.float32)  # rows: tangent axes and the bundle axis
        v = [(c - origin[i]).astype(np.float32) for i, c in enumerate(self._pts)]
        # (3, N): tangent-plane numerators and the distance along the axis, written per component
        qp = [E[r, 0] * v[0] + E[r, 1] * v[1] + E[r, 2] * v[2] for r in range(3)]
        front = qp[2] > 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            qpx, qpy = qp[0] / qp[2], qp[1] / qp[2]
        qr = [E[r, 0] * d[0] + E[r, 1] * d[1] + E[r, 2] * d[2] for r in range(3)]
        ray_ok = qr[2] > _MIN_AXIS_COS
        if not ray_ok.any() or not front.any():
            return miss
        ra = np.where(ray_ok, qr[2], np.float32(1))
        qrx, qry = qr[0] / ra, qr[1] / ra
        inf = np.float32(np.inf)

        def lo_hi(a, m):  # min and max of a over mask m, without gathering the subset
            return np.min(a, where=m, initial=inf), np.max(a, where=m, initial=-inf)

        (fx0, fx1), (fy0, fy1), (rx0, rx1), (ry0, ry1) = (lo_hi(qpx, front), lo_hi(qpy, front),
                                                          lo_hi(qrx, ray_ok), lo_hi(qry, ray_ok))
        lo = np.array([max(rx0, fx0), max(ry0, fy0)], np.float64) - 2 * self._cell
        hi = np.array([min(rx1, fx1), min(ry1, fy1)], np.float64) + 2 * self._cell
        if np.any(hi <= lo):
            return miss
        cell = self._cell
        gw, gh = (int(np.ceil(x)) for x in (hi - lo) / cell)
        if gw * gh > self._max_cells:  # a very wide bundle: coarser cells keep the image bounded
            cell *= float(np.sqrt(gw * gh / self._max_cells))
            gw, gh = (int(np.ceil(x)) for x in (hi - lo) / cell)
        gw, gh = max(gw, 1), max(gh, 1)
        inv = np.float32(1.0 / cell)
        cpx, cpy = np.floor((qpx - np.float32(lo[0])) * inv), np.floor((qpy - np.float32(lo[1])) * inv)
        inside = front & (cpx >= 0) & (cpx < gw) & (cpy >= 0) & (cpy < gh)
        idx = np.flatnonzero(inside)
        vi = [c[idx] for c in qp]
        dist = np.sqrt(vi[0] * vi[0] + vi[1] * vi[1] + vi[2] * vi[2])  # |v|: E is orthonormal
        flat = (cpy[idx].astype(np.float64) * gw + cpx[idx]).astype(np.int64)  # exact: float64 integers
        # nearest sample per cell (equal ranges go to the earlier pixel); only the samples that share a
        # cell are sorted (scenes.geometry.nearest_per_pixel), most cells holding one
        won, cells = nearest_per_pixel(flat, dist, gw * gh)
        best = np.full(gw * gh, np.inf, np.float32)
        owner = np.full(gw * gh, -1, np.int64)
        best[cells] = dist[won]
        owner[cells] = idx[won]
        best, owner = _fill_empty(best.reshape(gh, gw), owner.reshape(gh, gw))
        crx = np.floor((qrx - np.float32(lo[0])) * inv)
        cry = np.floor((qry - np.float32(lo[1])) * inv)
        r_in = ray_ok & (crx >= 0) & (crx < gw) & (cry >= 0) & (cry < gh)
        win, rng = miss
        j = np.flatnonzero(r_in)
        cell_of = (cry[j].astype(np.float64) * gw + crx[j]).astype(np.int64)
        w_j = owner.reshape(-1)[cell_of]
        win[j] = w_j
        rng[j] = np.where(w_j >= 0, best.reshape(-1)[cell_of], 0)
        return win, rng


def _fill_empty(best: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give each empty cell the nearest (smallest-range) sample among its 8 neighbours (the first in
    row-major neighbour order among equals); only the empty cells are visited."""
    empty = np.flatnonzero(owner.reshape(-1) < 0)
    if not empty.size:
        return best, owner
    h, w = best.shape
    pad_b = np.pad(best, 1, constant_values=np.inf).reshape(-1)
    pad_o = np.pad(owner, 1, constant_values=-1).reshape(-1)
    at = (empty // w + 1) * (w + 2) + empty % w + 1  # each empty cell in the padded grid
    nb_best = np.full(empty.size, np.inf, np.float32)
    nb_owner = np.full(empty.size, -1, np.int64)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == 0 and dx == 0:
                continue
            j = at + (dy * (w + 2) + dx)
            b = pad_b[j]
            better = b < nb_best
            nb_best[better] = b[better]
            nb_owner[better] = pad_o[j][better]
    best = best.copy()
    owner = owner.copy()
    best.reshape(-1)[empty] = nb_best
    owner.reshape(-1)[empty] = nb_owner
    return best, owner
