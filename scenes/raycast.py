"""`TrimeshRayCaster`: an independent, Mitsuba-free ray caster over a `Scene` (trimesh + Embree).

Used to cross-check the renderer's ground truth and to run geometry-dependent sensor models in
tests. Method:

1. All shapes are tessellated into one world-space mesh (`scenes.mesh.scene_to_trimesh`) and
   Embree (through trimesh's `RayMeshIntersector`, single precision) finds the first triangle hit
   by each ray.
2. The hit is then recomputed in double precision: the ray/plane intersection with that triangle
   (exact for boxes, rectangles and meshes); for spheres and cylinders the exact hit of the analytic
   solid the triangle belongs to (`scenes.quadric`, removing the tessellation error).
3. Range is the distance from the ray origin along the unit direction; the normal is the
   geometric normal (analytic for spheres and cylinders) flipped to face the ray; instance,
   semantic and NIR reflectance come from the shape.

Near-silhouette rays of spheres/cylinders that hit the inscribed tessellation can, in principle,
miss the analytic surface by a sliver; those keep the triangle hit.
"""

from __future__ import annotations

import warnings

import numpy as np

try:  # Embree through embreex (pinned in requirements.txt)
    from trimesh.ray.ray_pyembree import RayMeshIntersector
except ImportError:  # pragma: no cover - only without embreex
    from trimesh.ray.ray_triangle import RayMeshIntersector

    warnings.warn("embreex is not installed: scenes.raycast falls back to trimesh's pure-numpy ray caster "
                  "(same results, 10-100x slower)", RuntimeWarning, stacklevel=1)

from scenes import quadric
from scenes.frame import Frame, RayHits, pixel_rays
from scenes.mesh import CYLINDER_SECTIONS, SPHERE_SUBDIVISIONS, scene_to_trimesh
from scenes.scene import Scene

_KIND_CODE = {"box": 0, "rectangle": 1, "mesh": 2, "cylinder": 3, "sphere": 4}


class TrimeshRayCaster:
    """Implements `scenes.frame.RayCaster` for `scene` (world coordinates, metres)."""

    def __init__(self, scene: Scene, sections: int = CYLINDER_SECTIONS, subdivisions: int = SPHERE_SUBDIVISIONS,
                 analytic: bool = True):
        self.scene = scene
        self.analytic = bool(analytic)
        self.mesh = scene_to_trimesh(scene, sections, subdivisions)
        self._face_shape = np.asarray(self.mesh.face_attributes.get("shape_index", np.zeros(0, np.int64)))
        shapes = scene.shapes
        self._inst = np.array([s.instance_id for s in shapes], np.int32)
        self._sem = np.array([s.semantic for s in shapes], np.int32)
        self._nir = np.array([s.material.nir_reflectance for s in shapes], np.float32)
        self._kind = np.array([_KIND_CODE[s.kind] for s in shapes], np.int8)
        self._pose = np.array([s.pose for s in shapes], np.float64).reshape(-1, 4, 4)
        self._size = np.array([s.size for s in shapes], np.float64).reshape(-1, 3)
        self._tri = np.asarray(self.mesh.triangles, np.float64)
        self._fn = np.asarray(self.mesh.face_normals, np.float64) if len(self.mesh.faces) else np.zeros((0, 3))
        self._embree = RayMeshIntersector(self.mesh) if len(self.mesh.faces) else None

    # -- RayCaster -----------------------------------------------------------------------------
    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        if o.shape != d.shape:
            raise ValueError(f"cast: origins {o.shape} and directions {d.shape} differ")
        n = len(o)
        norm = np.linalg.norm(d, axis=1)
        if n and not np.all(norm > 0):
            raise ValueError("cast: zero-length ray direction")
        d = d / np.where(norm > 0, norm, 1.0)[:, None]
        rng = np.zeros(n, np.float64)
        hit = np.zeros(n, bool)
        normal = np.zeros((n, 3), np.float64)
        shape = np.full(n, -1, np.int64)
        if n and self._embree is not None:
            tri, ray = self._embree.intersects_id(o, d, multiple_hits=False, return_locations=False)
            tri = np.asarray(tri, np.int64)
            ray = np.asarray(ray, np.int64)
            fn = self._fn[tri]
            p0 = self._tri[tri, 0]
            denom = np.einsum("ij,ij->i", d[ray], fn)
            ok = np.abs(denom) > 1e-12
            t = np.einsum("ij,ij->i", p0 - o[ray], fn) / np.where(ok, denom, 1.0)
            ok &= t > 0
            ray, tri, t, fn = ray[ok], tri[ok], t[ok], fn[ok]
            rng[ray] = t
            hit[ray] = True
            normal[ray] = fn
            shape[ray] = self._face_shape[tri]
            if self.analytic:
                self._refine_quadrics(o, d, ray, shape[ray], rng, normal)
        facing = np.einsum("ij,ij->i", normal, d)
        normal[facing > 0] *= -1.0
        idx = np.where(hit, shape, 0)
        inst = np.where(hit, self._inst[idx] if len(self._inst) else 0, 0).astype(np.int32)
        sem = np.where(hit, self._sem[idx] if len(self._sem) else 0, 0).astype(np.int32)
        nir = np.where(hit, self._nir[idx] if len(self._nir) else 0, 0).astype(np.float32)
        return RayHits(range=rng.astype(np.float32), hit=hit, instance=inst, semantic=sem,
                       normal=normal.astype(np.float32), nir_reflectance=nir)

    def _refine_quadrics(self, o, d, ray, shape_idx, rng, normal) -> None:
        """Replace triangle hits on spheres / cylinders by the exact hit of the analytic solid
        (`scenes.quadric`), where that hit lies near the triangle's (the analytic surface encloses the
        inscribed mesh; a ray through the sliver between them keeps its triangle hit)."""
        kinds = self._kind[shape_idx]
        sel = np.nonzero((kinds == 3) | (kinds == 4))[0]
        if not len(sel):
            return
        r_ids, s_ids = ray[sel], shape_idx[sel]
        T = self._pose[s_ids]
        R, c = T[:, :3, :3], T[:, :3, 3]
        # poses are rigid: world -> object is (R^T, -R^T c)
        A = np.transpose(R, (0, 2, 1))
        b = -np.einsum("nij,nj->ni", A, c)
        radius = self._size[s_ids, 0]
        code = np.where(self._kind[s_ids] == 3, quadric.CYLINDER, quadric.SPHERE)
        t, nw = quadric.intersect(code, A, b, radius, self._size[s_ids, 2] / 2.0, o[r_ids], d[r_ids])
        good = np.isfinite(t) & (np.abs(t - rng[r_ids]) < 0.05 * radius + 1e-6)
        if not good.any():
            return
        rng[r_ids[good]] = t[good]
        normal[r_ids[good]] = nw[good]

    # -- convenience: a ray-cast G-buffer of a scene camera ----------------------------------------
    def frame(self, camera: int = 0) -> Frame:
        """A `Frame` of camera `camera` by ray casting through pixel centres (no renderer).

        depth/normal/instance/semantic/nir are exact G-buffer values (rays start on the near plane
        like a renderer's camera; hits beyond `far` are no-hits). `rgb` is NOT a rendering: it is the
        material albedo shaded by |cos| of the view angle, sRGB-encoded, for tests and previews.
        """
        cam = self.scene.cameras[camera]
        W, H = cam.width, cam.height
        d_cam = pixel_rays(cam.K, W, H, cam.distortion).reshape(-1, 3)  # z == 1
        R, c = cam.T_world_cam[:3, :3], cam.T_world_cam[:3, 3]
        d_world = d_cam @ R.T
        length = np.linalg.norm(d_cam, axis=1)
        start = c + d_world * cam.near  # point on the near plane (planar z = near)
        hits = self.cast(start, d_world)
        rng_total = hits.range.astype(np.float64) + cam.near * length
        z = np.where(hits.hit, rng_total / length, 0.0)
        valid = hits.hit & (z <= cam.far)
        depth = np.where(valid, z, 0.0).astype(np.float32).reshape(H, W)
        n_cam = (hits.normal.astype(np.float64) @ R) * valid[:, None]
        inst = np.where(valid, hits.instance, 0).astype(np.int32).reshape(H, W)
        sem = np.where(valid, hits.semantic, 0).astype(np.int32).reshape(H, W)
        nir = np.where(valid, hits.nir_reflectance, 0).astype(np.float32).reshape(H, W)
        albedo = np.zeros((int(self._inst.max(initial=0)) + 1, 3))
        for s in self.scene.shapes:
            albedo[s.instance_id] = s.material.albedo
        cosv = np.abs(np.einsum("ij,ij->i", n_cam, d_cam / length[:, None]))
        lin = albedo[inst.ravel()] * (0.35 + 0.65 * cosv)[:, None]
        srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(np.clip(lin, 0, 1), 1 / 2.4) - 0.055)
        rgb = np.clip(np.round(srgb * 255), 0, 255).astype(np.uint8).reshape(H, W, 3)
        return Frame(rgb=rgb, depth=depth, normal=n_cam.astype(np.float32).reshape(H, W, 3), instance=inst,
                     semantic=sem, nir_reflectance=nir, K=np.asarray(cam.K, np.float64),
                     T_world_cam=np.asarray(cam.T_world_cam, np.float64), raycaster=self,
                     rig={k: np.asarray(v) for k, v in self.scene.rig.items()}, scene_name=self.scene.name,
                     distortion=tuple(cam.distortion))
