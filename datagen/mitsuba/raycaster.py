"""Ray queries against a loaded Mitsuba scene: the G-buffer's primary rays and `MitsubaRayCaster`.

`intersect` casts N world-space rays and returns, per ray, the range along the unit direction
(metres, from the ray origin: these rays start exactly at their origin, so there is no near-clip
offset to correct, unlike Mitsuba's sensor rays, docs/mitsuba.md sec. 3), the hit flag,
instance / semantic / NIR reflectance gathered from the per-scene id tables through the shape's
registry id (sec. 6), the geometric normal turned to face the ray, and optionally the BSDF's diffuse
reflectance (the denoiser's albedo guide). Hits on area-light panels are looked through (the panel
is not a `Scene` shape); hits on parked pool slots count as misses.

JIT variants (llvm_ad_rgb) trace all rays in one vectorized call. Normally only Mitsuba's
*preliminary* intersection runs (t, primitive index, barycentrics, shape pointer), and the geometric
normal and albedo are computed here in numpy from what the `LoadedScene` last wrote: mesh face
normals from the same float32 vertices, analytic sphere / cylinder / disk normals and uv from the
object-space hit point, and the principled BSDF's base-colour bitmap looked up bilinearly at uv.
Why: the full `ray_intersect` builds the SurfaceInteraction through a Dr.Jit virtual call over every
shape (and the albedo through a second one over every BSDF), whose cost is fixed per call and grows
with the number of live shapes (measured on a generated street, ~1,300 Mitsuba shapes, 2 cores:
150 ms for 1,000 rays, vs 0.6 ms for the preliminary path). For many rays in a scene with few
shapes (every scene once merged into one mesh, `datagen.mitsuba.merged`) Mitsuba's own vectorized
evaluation is faster, so it is used there (`RAYS_PER_SHAPE`), with the id-table lookups as gathers in
the same kernel (docs/mitsuba.md sec. 15). Both paths give the same hits, ranges
and ids; normals agree to 1e-6 on meshes and ~1e-4 on thin analytic shapes, where Mitsuba's float32
hit point limits its own normal, albedo to ~1e-4 (tests/datagen/test_raycaster.py). The scalar
fallback loops in Python (~10-20 us per ray) and gives the same answers.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from datagen.mitsuba import merged
from datagen.mitsuba.constants import CLS_MERGED, CLS_OBJECT, CLS_PASS
from datagen.mitsuba.loaded import LoadedScene
from datagen.mitsuba.surface import albedo, facing, facing_sign, surface
from scenes.frame import RayHits
from scenes.scene import Scene

MAX_PASS_THROUGH = 8  # light panels and analytic-shape proxies looked through before giving up (then: miss)
PASS_EPS = 1e-4  # metres: restart offset behind a light panel
# Albedo path choice. Mitsuba's full interaction + BSDF call costs ~0.13 ms per Mitsuba shape per call
# (fixed, the vcalls) plus ~0.14 us per ray; the numpy uv/bitmap lookup costs ~0.3 us per ray more than
# that (measured on 2 shared cores: generated street, 1,344 shapes; warehouse_black, 68 shapes; 640x480).
# Break-even: n_rays ~ 0.13 ms / 0.3 us ~ 400 rays per shape. Without albedo the full path is also no slower
# on the merged mesh (3 shapes, 307k incoherent rays: warehouse_black 85 vs 89 ms, street 203 vs 302 ms).
RAYS_PER_SHAPE = 400


def _rid_tables(loaded: LoadedScene) -> dict[str, np.ndarray]:
    """Registry-id indexed copies of the slot tables (JIT), cached per scene generation."""
    cache = getattr(loaded, "_rid_cache", None)
    if cache is not None and cache[0] == loaded.generation:
        return cache[1]
    tabs = loaded.id_tables()
    flat = loaded.rid_flat
    safe = np.clip(flat, 0, None)
    out = {}
    for name, tab in tabs.items():
        vals = tab[safe] if len(tab) else np.zeros(len(flat), tab.dtype)
        vals = np.where(flat >= 0, vals, 0).astype(tab.dtype)
        out[name] = vals
    out["cls"] = np.where(flat == -2, CLS_PASS, out["cls"]).astype(np.int32)
    loaded._rid_cache = (loaded.generation, out)
    return out


def intersect(loaded: LoadedScene, origins: np.ndarray, directions: np.ndarray, coherent: bool = False,
              with_albedo: bool = False) -> dict[str, np.ndarray]:
    """Cast rays (origins (N, 3) or (3,), unit directions (N, 3), world, float64) into `loaded`.

    Returns numpy arrays: hit (N,) bool, range (N,) float64 metres (0 where no hit), instance,
    semantic (N,) int32, nir (N,) float32, normal (N, 3) float32 world, facing the ray, and with
    `with_albedo` albedo (N, 3) float32 linear RGB."""
    mi.set_variant(loaded.variant)
    d = np.asarray(directions, np.float64).reshape(-1, 3)  # any layout: only columns and rows are read
    n = len(d)
    o = np.broadcast_to(np.asarray(origins, np.float64), (n, 3))
    res = {
        "hit": np.zeros(n, bool), "range": np.zeros(n, np.float64), "instance": np.zeros(n, np.int32),
        "semantic": np.zeros(n, np.int32), "nir": np.zeros(n, np.float32), "normal": np.zeros((n, 3), np.float32),
    }
    if with_albedo:
        res["albedo"] = np.zeros((n, 3), np.float32)
    if n == 0:
        return res
    one = _intersect_jit if loaded.jit else _intersect_scalar
    keys = ("instance", "semantic", "nir", "normal") + (("albedo",) if with_albedo else ())
    r = one(loaded, o, d, coherent, with_albedo)
    obj = r["cls"] == CLS_OBJECT
    res["hit"] = obj
    # the per-ray arrays of `one` are fresh: zero the non-hits in place (the same values as a select
    # into new arrays, without a copy per key of 300k rows)
    todo = np.flatnonzero(r["cls"] == CLS_PASS)
    step = r["t"][todo] + PASS_EPS
    miss = np.flatnonzero(~obj)
    res["range"] = r["t"].astype(np.float64, copy=False)
    res["range"][miss] = 0.0
    for key in keys:
        res[key] = r[key].astype(res[key].dtype, copy=False)
        res[key][miss] = 0
    if len(todo) == 0:
        return res
    offset = np.zeros(n, np.float64)  # distance already travelled through light panels
    cur_o = np.array(o, np.float64)
    cur_o[todo] += d[todo] * step[:, None]
    offset[todo] += step
    for _ in range(MAX_PASS_THROUGH):
        r = one(loaded, cur_o[todo], d[todo], coherent, with_albedo)
        obj = r["cls"] == CLS_OBJECT
        idx = todo[obj]
        res["hit"][idx] = True
        res["range"][idx] = offset[idx] + r["t"][obj]
        for key in keys:
            res[key][idx] = r[key][obj]
        again = r["cls"] == CLS_PASS
        if not again.any():
            break
        todo = todo[again]
        step = r["t"][again] + PASS_EPS
        cur_o[todo] = cur_o[todo] + d[todo] * step[:, None]
        offset[todo] += step
    return res


def aligned_copy(a: np.ndarray, alignment: int = 64) -> np.ndarray:
    """Contiguous float32 copy whose data starts on a 64-byte boundary. Dr.Jit maps numpy memory
    directly and emits `align 64` or `align 1` loads depending on the pointer, so arbitrary numpy
    alignment would make the same kernel compile in up to 2^inputs variants (measured: a cache miss
    on about every second frame without this)."""
    n = a.size
    buf = np.empty(n + alignment // 4, np.float32)
    off = (-buf.ctypes.data % alignment) // 4
    out = buf[off:off + n]
    out[:] = np.ravel(a)
    return out


def _rays(o: np.ndarray, d: np.ndarray):
    dx, dy, dz = (mi.Float(aligned_copy(a)) for a in (d[:, 0], d[:, 1], d[:, 2]))
    if len(o) > 1 and o.strides[0] == 0:
        # one origin for every ray (a camera-like bundle): three opaque scalars that Dr.Jit broadcasts,
        # not three copies of N floats; opaque, so a new origin is a new value, not a new kernel
        org = mi.Point3f(*(dr.opaque(mi.Float, float(np.float32(c))) for c in o[0]))
    else:
        org = mi.Point3f(*(mi.Float(aligned_copy(a)) for a in (o[:, 0], o[:, 1], o[:, 2])))
    return mi.Ray3f(org, mi.Vector3f(dx, dy, dz))


def _intersect_jit_fast(loaded, o, d, coherent, with_albedo=False):
    """Preliminary intersection only (t, primitive, shape, barycentrics; no surface-interaction or BSDF
    vcall, whose fixed cost grows with the number of shapes: ~150 ms for ~1,300 Mitsuba shapes) plus
    numpy normals and albedo (`datagen.mitsuba.surface`)."""
    tabs = _rid_tables(loaded)
    pi = loaded.mi_scene.ray_intersect_preliminary(_rays(o, d), bool(coherent))
    valid = pi.is_valid()
    rid = dr.reinterpret_array(mi.UInt32, pi.shape)
    t = dr.select(valid, pi.t, 0.0)
    prim = pi.prim_index
    outs = [t, rid, prim, valid] + ([pi.prim_uv] if with_albedo else [])
    dr.eval(*outs)
    valid_np = np.array(valid, dtype=bool)
    rid_np = np.array(rid, dtype=np.int64)
    rid_np = np.where(valid_np & (rid_np < len(tabs["cls"])), rid_np, 0)
    cls = np.where(valid_np, tabs["cls"][rid_np], 0)
    t_np = np.array(t, np.float64)
    nrm = np.zeros((len(d), 3), np.float32)
    out = {"cls": cls, "t": t_np, "instance": tabs["instance"][rid_np], "semantic": tabs["semantic"][rid_np],
           "nir": tabs["nir"][rid_np], "normal": nrm}
    prim_np = np.array(prim, np.int64)
    on_merged = merged.resolve(loaded, cls, prim_np, out)
    if with_albedo:
        out["albedo"] = np.zeros((len(d), 3), np.float32)
    obj = np.flatnonzero(cls == CLS_OBJECT)
    if len(obj):
        d_obj, r_obj = d[obj], rid_np[obj]
        p = o[obj] + d_obj * t_np[obj, None]
        puv = None
        if with_albedo:
            puv = np.stack([np.array(pi.prim_uv.x), np.array(pi.prim_uv.y)], axis=1)[obj].astype(np.float64)
        p_obj = prim_np[obj]
        n_obj, uv = surface(loaded, r_obj, p_obj, p, puv)
        nrm[obj] = facing(n_obj, d_obj)
        if with_albedo:
            out["albedo"][obj] = albedo(loaded, r_obj, uv, p_obj)
    merged.refine(loaded, o, d, on_merged, out)
    return out


def _intersect_jit(loaded, o, d, coherent, with_albedo):
    """The fast path, except for many rays in a scene with few shapes: there Mitsuba's own vectorized
    normal, uv and bitmap evaluation beats numpy (see RAYS_PER_SHAPE)."""
    if len(d) > RAYS_PER_SHAPE * len(loaded.shape_slot):
        return _intersect_jit_full(loaded, o, d, coherent, with_albedo)
    return _intersect_jit_fast(loaded, o, d, coherent, with_albedo)


def _jit_rid_tables(loaded: LoadedScene) -> dict:
    """Dr.Jit copies of the registry-id tables (`_rid_tables`), cached per scene generation, so the full
    path gathers ids inside its kernel (the merged mesh's face tables: `merged.resolve_jit`). The table
    size enters as an opaque value, never as a kernel literal."""
    cache = getattr(loaded, "_jit_rid_cache", None)
    if cache is not None and cache[0] == loaded.generation:
        return cache[1]
    tabs = _rid_tables(loaded)
    j = {"n_rid": dr.opaque(mi.UInt32, len(tabs["cls"])), "cls": merged.jit_column(tabs["cls"], "Int32"),
         **{key: merged.jit_column(tabs[key], tp) for key, tp in merged.FACE_IDS.items()}}
    loaded._jit_rid_cache = (loaded.generation, j)
    return j


def _intersect_jit_full(loaded, o, d, coherent, with_albedo):
    """Mitsuba's full `SurfaceInteraction` (a vcall over every shape for t, n, uv, frames; then a BSDF
    vcall for the albedo). The id lookups (`_rid_tables`, then the merged mesh's face tables,
    `merged.resolve_jit`) are gathers in the same kernel: the same values as the numpy lookups, without
    300k-row gathers and scatters in numpy."""
    j = _jit_rid_tables(loaded)
    ray = _rays(o, d)
    si = loaded.mi_scene.ray_intersect(ray, mi.RayFlags.All, bool(coherent))
    valid = si.is_valid()
    rid = dr.reinterpret_array(mi.UInt32, si.shape)
    rid = dr.select(valid & (rid < j["n_rid"]), rid, 0)
    cls = dr.select(valid, dr.gather(mi.Int32, j["cls"], rid), 0)
    ids = {key: dr.gather(getattr(mi, tp), j[key], rid) for key, tp in merged.FACE_IDS.items()}
    cls, ids, quadric, face = merged.resolve_jit(loaded, cls, si.prim_index, ids)
    t = dr.select(valid, si.t, 0.0)
    outs = [t, si.n, cls, quadric, *ids.values()]
    if with_albedo:
        alb = si.bsdf(ray).eval_diffuse_reflectance(si, valid)
        outs.append(alb)
    dr.eval(*outs)
    cols = [np.asarray(c) for c in (si.n.x, si.n.y, si.n.z)]
    sign = facing_sign(*cols, d)
    nrm = np.empty((len(d), 3), np.float32)
    for k, c in enumerate(cols):  # the flip (an exact sign change) fused into the copy out of Dr.Jit
        np.multiply(c, sign, out=nrm[:, k])
    out = {"cls": np.array(cls, np.int32), "t": np.array(t, np.float64),
           "instance": np.array(ids["instance"], np.int32), "semantic": np.array(ids["semantic"], np.int32),
           "nir": np.array(ids["nir"], np.float32), "normal": nrm}
    if with_albedo:
        out["albedo"] = np.stack([np.array(alb.x), np.array(alb.y), np.array(alb.z)], axis=1).astype(np.float32)
    proxy = np.flatnonzero(np.array(quadric, np.int32) >= 0)  # merged hits on a sphere / cylinder proxy
    if len(proxy):
        merged.refine(loaded, o, d, (proxy, np.array(face, np.int64)[proxy]), out)
    return out


def _intersect_scalar(loaded, o, d, coherent, with_albedo):
    tabs = loaded.id_tables()
    n = len(d)
    cls = np.zeros(n, np.int32)
    t = np.zeros(n, np.float64)
    flat = np.zeros(n, np.int64)
    prim = np.zeros(n, np.int64)
    nrm = np.zeros((n, 3), np.float32)
    alb = np.zeros((n, 3), np.float32)
    scene = loaded.mi_scene
    sid_flat = loaded.sid_flat
    for k in range(n):
        ray = mi.Ray3f(mi.Point3f(*o[k]), mi.Vector3f(*d[k]))
        si = scene.ray_intersect(ray)
        if not si.is_valid():
            continue
        f = sid_flat.get(si.shape.id(), -1)
        if f == -2:
            cls[k] = CLS_PASS
            t[k] = si.t
            continue
        if f < 0 or tabs["cls"][f] not in (CLS_OBJECT, CLS_MERGED):
            continue
        cls[k] = tabs["cls"][f]
        t[k] = si.t
        flat[k] = f
        prim[k] = si.prim_index
        nrm[k] = (si.n[0], si.n[1], si.n[2])
        if with_albedo:
            a = si.bsdf().eval_diffuse_reflectance(si)
            alb[k] = (a[0], a[1], a[2])
    out = {"cls": cls, "t": t, "instance": np.where(cls == CLS_OBJECT, tabs["instance"][flat], 0),
           "semantic": np.where(cls == CLS_OBJECT, tabs["semantic"][flat], 0),
           "nir": np.where(cls == CLS_OBJECT, tabs["nir"][flat], 0).astype(np.float32), "normal": facing(nrm, d)}
    on_merged = merged.resolve(loaded, cls, prim, out)
    if with_albedo:
        out["albedo"] = alb
    merged.refine(loaded, o, d, on_merged, out)
    return out


class MitsubaRayCaster:
    """`scenes.frame.RayCaster` over the Mitsuba scene a `Frame` was rendered from.

    The renderer reuses one loaded Mitsuba scene for every `Scene` of the same structure; if that
    scene has since been rewritten for another `Scene`, `cast` writes this caster's scene back
    first (~10-50 ms), so an old Frame's caster stays correct."""

    def __init__(self, loaded: LoadedScene, scene: Scene):
        self._loaded = loaded
        self._scene = scene
        self._generation = loaded.generation

    @property
    def scene(self) -> Scene:
        return self._scene

    def loaded(self) -> LoadedScene:
        """The loaded Mitsuba scene holding this caster's `Scene` (written back first if it was reused)."""
        if self._loaded.generation != self._generation or self._loaded.current is not self._scene:
            self._loaded.apply(self._scene)
            self._generation = self._loaded.generation
        return self._loaded

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """`scenes.frame.RayCaster.cast`. Rays that all share one origin (a (3,) origin, or an (N, 3)
        broadcast of one, stride 0) are a camera-like bundle and are traced with Embree's coherent
        flag: the same hits, ~1/3 less traversal time for a pinhole grid (docs/mitsuba.md sec. 15)."""
        d = np.asarray(directions, np.float64)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"MitsubaRayCaster.cast: directions must be (N, 3), got {d.shape}")
        o = np.asarray(origins, np.float64)
        if o.shape not in ((3,), d.shape):
            raise ValueError(f"MitsubaRayCaster.cast: origins must be (3,) or {d.shape}, got {o.shape}")
        one_origin = o.ndim == 1 or (len(o) > 0 and o.strides[0] == 0)
        if one_origin:
            o = np.array(o.reshape(-1, 3)[0] if o.ndim == 2 else o)
        # |d|^2 once: finite and > 0 for every ray iff the directions are usable (a NaN or inf
        # component makes it NaN or inf); the same sum and sqrt as np.linalg.norm, so the same bits
        sq = d[:, 0] * d[:, 0]
        sq += d[:, 1] * d[:, 1]
        sq += d[:, 2] * d[:, 2]
        if not (np.isfinite(sq).all() and np.isfinite(o).all()):
            raise ValueError("MitsubaRayCaster.cast: origins/directions contain NaN or inf")
        if not (sq > 0).all():
            raise ValueError(f"MitsubaRayCaster.cast: {int((~(sq > 0)).sum())} directions have zero length")
        r = intersect(self.loaded(), o, d / np.sqrt(sq)[:, None], coherent=one_origin)
        return RayHits(range=r["range"].astype(np.float32), hit=r["hit"], instance=r["instance"],
                       semantic=r["semantic"], normal=r["normal"], nir_reflectance=r["nir"])
