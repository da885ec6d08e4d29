"""Mitsuba 3 ground truth: `Renderer.render(scene) -> scenes.frame.Frame` and `render_frame`.

Per frame (docs/mitsuba.md is the source of every number and pitfall cited here):

1. Scene: written into a pooled, already compiled Mitsuba scene that it fits, through `mi.traverse`
   (no per-frame LLVM recompile, sec. 10; see `datagen.mitsuba.pool` for the pool policy).
2. G-buffer: our own rays through the exact pixel centres, d = R K^-1 [c + 0.5, r + 0.5, 1], from
   the camera centre (`datagen.mitsuba.raycaster.intersect`). Planar depth z = range * dot(d, forward) in
   float64: no near-clip offset (sec. 3) and no reconstruction-filter blur (sec. 3). Instance,
   semantic and NIR reflectance come from id tables gathered by registry id (sec. 6); the normal is
   the geometric normal, turned to face the camera, expressed in the OpenCV camera frame. A camera
   with Brown-Conrady `distortion` casts the undistorted ray of each pixel centre instead
   (`scenes.geometry.camera_rays` -> `scenes.distortion`).
3. RGB: Mitsuba's `path` integrator (max depth 6, Russian roulette from depth 2:
   `datagen.mitsuba.loaded`) driven with our own primary rays: pixel
   (c, r) takes spp samples at (c + xi_1, r + xi_2) from an `independent` sampler seeded with
   `seed`, and each sample lands in its own pixel (a box filter, sec. 3 / 13). Tracing the rays
   ourselves maps every OpenCV camera exactly (fx != fy, off-centre principal point, skew), which
   Mitsuba's square-pixel `perspective` sensor cannot. With lens distortion each jittered sample
   interpolates the exact undistorted rays of its pixel's corners (`scenes.distortion.unproject`,
   the G-buffer's model; error ~2e-4 px), a table passed as data, so RGB and G-buffer stay
   registered and the kernel does not change from frame to frame. The scalar fallback renders
   through a matching `perspective` sensor instead (a Python loop over rays would be too slow); it
   has no lens model and refuses distorted cameras.
   `roulette=False` renders every path to the full depth instead: the same expected image (roulette
   is unbiased) with about 1/1.5 the variance per sample in a room lit by interreflection, at ~1.1x
   the time: what a reference image is for (`bench/render.py`).
4. Sensor passes (`render_passes`, after `render`): the light-transport images sensors ask for
   (`scenes.frame.SensorPass`, e.g. a ToF's ambient light in its band, `datagen.mitsuba.passes`),
   from the sensor's own pose and grid against the same loaded scene.
5. Denoise: OIDN "fast" with the G-buffer albedo and normal as noise-free guides (sec. 13); in the CUDA
   variant Mitsuba's OptiX denoiser with the same guides (`datagen.mitsuba.denoise.make_denoiser`).
6. Tone: linear radiance * exposure -> sRGB (IEC 61966-2-1 transfer curve) -> uint8. The exposure is
   `scene.params["exposure"]` when the generator sets it, else 1 (radiance 1 = white).

Determinism: the box filter makes the same seed give bit-identical RGB with any thread count
(sec. 14); the G-buffer has no randomness.
"""

from __future__ import annotations

import functools
import math
import time
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

from datagen.mitsuba import select_variant
from datagen.mitsuba.constants import MAX_DEPTH
from datagen.mitsuba.denoise import make_denoiser
from datagen.mitsuba.loaded import path_integrator
from datagen.mitsuba.passes import PASSES
from datagen.mitsuba.pool import ScenePool
from datagen.mitsuba.raycaster import MitsubaRayCaster, intersect
from scenes.frame import Frame, SensorPass
from scenes.geometry import camera_rays, rotate
from scenes.scene import Camera, Scene

MAX_SAMPLES_PER_PASS = 1 << 23  # ~8.4 M paths per kernel launch keeps peak memory < ~1 GB
DENOISE_QUALITY = "fast"  # 33.4 dB at spp 4 for 0.15 s; "high" adds ~0.6 dB for ~0.5 s more (sec. 13)


def linear_to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB (IEC 61966-2-1), clipped to [0, 1] first."""
    x = np.clip(np.nan_to_num(rgb, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.round(y * 255.0).astype(np.uint8)


def _pass_seed(seed: int, p: int) -> int:
    """Seed of sample pass p (pass 0 uses `seed` itself, so low spp is one plain Mitsuba pass)."""
    if p == 0:
        return seed & 0xFFFFFFFF
    return (seed * 0x9E3779B1 + p * 0x85EBCA77 + 0x165667B1) & 0xFFFFFFFF


class Renderer:
    """Renders `Scene`s to `Frame`s; reuse one per worker process (it keeps compiled scenes).

    variant: "llvm_ad_rgb" (default when available), "scalar_rgb" (fallback), or "cuda_ad_rgb".
    threads: Dr.Jit worker threads (`dr.set_thread_count`, process-wide) and OIDN worker threads
        (per Renderer); default: all cores.
    After each `render`, `last_timings` holds seconds per stage: scene_build (pool lookup and
    parameter update, incl. a first-time load), gbuffer, path_trace, denoise, total, and
    `structure_built` (True when a new Mitsuba scene had to be loaded and compiled).
    merge: put every shape into one Mitsuba mesh with one BSDF and per-face ids and materials
        (`datagen.mitsuba.merged`; the frame's cost no longer grows with the number of objects, same
        G-buffer); False keeps one Mitsuba shape per object.
    """

    def __init__(self, variant: str | None = None, threads: int | None = None, denoise_quality: str = DENOISE_QUALITY,
                 max_structures: int = 1, merge: bool = True):
        self.variant = select_variant(variant)
        if threads is not None:
            if int(threads) < 1:
                raise ValueError(f"Renderer threads must be >= 1, got {threads!r}")
            dr.set_thread_count(int(threads))
        if denoise_quality not in ("fast", "balanced", "high"):
            raise ValueError(f"denoise_quality must be fast, balanced or high, got {denoise_quality!r}")
        self.denoise_quality = denoise_quality
        self.threads = None if threads is None else int(threads)
        self._denoiser = None  # created on first use (OIDN start-up costs ~1 s)
        self.pool = ScenePool(self.variant, max_structures=max_structures, merge=merge)
        mi.set_variant(self.variant)
        self._sampler = mi.load_dict({"type": "independent"})
        self._full_depth = None  # the path integrator without Russian roulette, made on first use
        self.last_timings: dict = {}
        self._warned_square = False
        self._warned_passes = False

    # ------------------------------------------------------------------------------------------
    def render(self, scene: Scene, camera: int = 0, spp: int = 4, denoise: bool = True, seed: int = 0,
               roulette: bool = True) -> Frame:
        """Render camera `camera` of `scene`: RGB at `spp` samples per pixel (OIDN-denoised when
        `denoise`), exact G-buffer, and a `MitsubaRayCaster` over the same scene. `roulette=False`:
        no Russian roulette (module docstring, step 3), for reference images."""
        if not isinstance(scene, Scene):
            raise TypeError(f"Renderer.render: scene must be a scenes.Scene, got {type(scene).__name__}")
        if not scene.cameras:
            raise ValueError(f"scene {scene.name!r} has no camera")
        n_cam = len(scene.cameras)
        if isinstance(camera, bool) or not isinstance(camera, (int, np.integer)) or not 0 <= camera < n_cam:
            raise ValueError(f"camera must be an index in [0, {len(scene.cameras)}) for scene {scene.name!r}, "
                             f"got {camera!r}")
        if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
            raise ValueError(f"spp must be an integer >= 1, got {spp!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        exposure = scene.params.get("exposure", 1.0) if isinstance(scene.params, dict) else 1.0
        if isinstance(exposure, bool) or not isinstance(exposure, (int, float)) or not (
                math.isfinite(exposure) and exposure > 0):
            raise ValueError(f"scene {scene.name!r}: params['exposure'] must be a positive number, got {exposure!r}")
        exposure = float(exposure)
        cam = scene.cameras[int(camera)]
        cam.validate()
        mi.set_variant(self.variant)
        t0 = time.perf_counter()
        loaded, built = self.pool.get(scene)
        t1 = time.perf_counter()

        if cam.distortion and not loaded.jit:
            raise ValueError(f"camera {cam.name!r} has lens distortion, which the scalar_rgb fallback (Mitsuba's "
                             "pinhole perspective sensor) cannot render; install libLLVM for llvm_ad_rgb")
        origin, dirs = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height, cam.distortion)
        g = intersect(loaded, origin, dirs, coherent=True, with_albedo=bool(denoise))
        T = np.asarray(cam.T_world_cam, np.float64)
        R = T[:3, :3]
        forward = R[:, 2]
        z = g["range"] * (dirs[:, 0] * forward[0] + dirs[:, 1] * forward[1] + dirs[:, 2] * forward[2])
        far = g["hit"] & (z > cam.far)
        hit = g["hit"] & ~far
        H, W = int(cam.height), int(cam.width)
        depth = np.where(hit, z, 0.0).astype(np.float32).reshape(H, W)
        n_world = np.where(hit[:, None], g["normal"], 0.0)
        normal = rotate(R.T, n_world).astype(np.float32).reshape(H, W, 3)  # world -> camera: R^T n
        instance = np.where(hit, g["instance"], 0).astype(np.int32).reshape(H, W)
        semantic = np.where(hit, g["semantic"], 0).astype(np.int32).reshape(H, W)
        nir = np.where(hit, g["nir"], 0.0).astype(np.float32).reshape(H, W)
        t2 = time.perf_counter()

        integrator = loaded.mi_scene.integrator() if roulette else self._integrator_full_depth()
        if loaded.jit:
            lin = self._path_trace_jit(loaded, cam, int(spp), int(seed), integrator)
        else:
            lin = self._path_trace_scalar(loaded, cam, int(spp), int(seed), integrator)
        t3 = time.perf_counter()
        if denoise:
            if self._denoiser is None:  # OptiX on CUDA, else OIDN with the same thread budget as Dr.Jit
                self._denoiser = make_denoiser(self.variant, self.threads)
            albedo = np.where(hit[:, None], g["albedo"], 0.0).reshape(H, W, 3)
            guide = normal if self._denoiser.camera_normals else n_world.reshape(H, W, 3)
            lin = self._denoiser(lin, albedo, guide, quality=self.denoise_quality)
        t4 = time.perf_counter()
        rgb = linear_to_srgb8(lin * exposure)
        self.last_timings = {"scene_build": t1 - t0, "gbuffer": t2 - t1, "path_trace": t3 - t2, "denoise": t4 - t3,
                             "total": time.perf_counter() - t0, "structure_built": built}
        return Frame(rgb=rgb, depth=depth, normal=normal, instance=instance, semantic=semantic, nir_reflectance=nir,
                     K=np.array(cam.K, np.float64), T_world_cam=T.copy(), raycaster=MitsubaRayCaster(loaded, scene),
                     rig={k: np.array(v, np.float64) for k, v in scene.rig.items()}, scene_name=scene.name,
                     distortion=tuple(cam.distortion))

    def render_passes(self, frame: Frame, requests, seed: int = 0) -> dict[SensorPass, np.ndarray]:
        """The sensor passes `requests` (`scenes.frame.SensorPass`) of a frame this renderer made, each a
        float32 image of the request's `shape` (`datagen.mitsuba.passes`); `seed` drives their sampling (the
        frame's render seed: a pass is as reproducible as the RGB). Seconds per pass kind are added to
        `last_timings` as "pass_<kind>"."""
        caster = frame.raycaster
        if not isinstance(caster, MitsubaRayCaster):
            raise ValueError("render_passes: the frame was not rendered by this backend (no Mitsuba ray caster)")
        out = {}
        if not caster.loaded().jit:
            # the passes trace in Dr.Jit: the scalar_rgb fallback renders none, and the sensors run without
            # them (a ToF then omits ambient light and traces no multipath, docs/tof.md)
            if requests and not self._warned_passes:
                warnings.warn("scalar_rgb fallback: no sensor passes (a ToF's ambient light and traced multipath are "
                              "left out); install libLLVM for llvm_ad_rgb", RuntimeWarning, stacklevel=2)
                self._warned_passes = True
            return out
        for req in dict.fromkeys(requests):
            if not isinstance(req, SensorPass):
                raise TypeError(f"render_passes: requests must be scenes.frame.SensorPass, got {type(req).__name__}")
            t0 = time.perf_counter()
            mi.set_variant(self.variant)
            out[req] = PASSES[req.kind](caster.loaded(), caster.scene, req, int(seed), frame)
            key = f"pass_{req.kind}"
            self.last_timings[key] = self.last_timings.get(key, 0.0) + time.perf_counter() - t0
        return out

    def _integrator_full_depth(self):
        """The scene's `path` integrator (same max depth) with Russian roulette disabled: Mitsuba
        applies it only at depths above rr_depth, and no path goes deeper than max_depth."""
        if self._full_depth is None:
            self._full_depth = mi.load_dict(path_integrator(rr_depth=MAX_DEPTH))
        return self._full_depth

    # ------------------------------------------------------------------------------------------
    def _path_trace_jit(self, loaded, cam, spp: int, seed: int, integrator) -> np.ndarray:
        """Linear RGB (H, W, 3) float32, mean of spp box-filtered samples per pixel."""
        W, H = int(cam.width), int(cam.height)
        per_pass = max(1, min(spp, MAX_SAMPLES_PER_PASS // (W * H)))
        acc = np.zeros((H * W, 3), np.float64)
        done, p = 0, 0
        while done < spp:
            s = min(per_pass, spp - done)
            acc += self._trace_pass(loaded, cam, s, _pass_seed(seed, p), integrator) * s
            done += s
            p += 1
        return (acc / spp).astype(np.float32).reshape(H, W, 3)

    def _trace_pass(self, loaded, cam, s: int, seed: int, integrator) -> np.ndarray:
        W, H = int(cam.width), int(cam.height)
        n = W * H * s
        K = np.asarray(cam.K, np.float64)
        T = np.asarray(cam.T_world_cam, np.float64)

        def op(x):  # opaque: camera values change per scene and must not be baked into the kernel
            return dr.opaque(mi.Float, float(x))

        sampler = self._sampler
        sampler.seed(dr.opaque(mi.UInt32, seed), n)
        idx = dr.arange(mi.UInt32, n)
        pix = idx // s
        xi = sampler.next_2d()
        u = mi.Float(pix % W) + xi.x
        v = mi.Float(pix // W) + xi.y
        if cam.distortion:
            # the sample at (c + xi_1, r + xi_2) takes the bilinear interpolation of the exact rays
            # through its pixel's four corners: within ~5e-7 of the Newton solution (~2e-4 px at
            # f = 450 px, below what the box filter resolves); the table is data, not kernel code
            gx, gy = _corner_rays(K, cam.distortion, W, H)
            i00 = (pix // W) * (W + 1) + pix % W
            i10 = i00 + (W + 1)

            def lerp(g):
                top = dr.lerp(dr.gather(mi.Float, g, i00), dr.gather(mi.Float, g, i00 + 1), xi.x)
                bottom = dr.lerp(dr.gather(mi.Float, g, i10), dr.gather(mi.Float, g, i10 + 1), xi.x)
                return dr.lerp(top, bottom, xi.y)

            x, y = lerp(gx), lerp(gy)
        else:
            fx, fy, cx, cy, sk = (op(K[0, 0]), op(K[1, 1]), op(K[0, 2]), op(K[1, 2]), op(K[0, 1]))
            y = (v - cy) / fy
            x = (u - cx - sk * y) / fx
        Rm = [[op(T[i, j]) for j in range(3)] for i in range(3)]
        d = mi.Vector3f(Rm[0][0] * x + Rm[0][1] * y + Rm[0][2], Rm[1][0] * x + Rm[1][1] * y + Rm[1][2],
                        Rm[2][0] * x + Rm[2][1] * y + Rm[2][2])
        o = mi.Point3f(op(T[0, 3]), op(T[1, 3]), op(T[2, 3]))
        ray = mi.Ray3f(o, dr.normalize(d))
        spec, _, _ = integrator.sample(loaded.mi_scene, sampler, ray)
        spec = mi.Vector3f(spec.x, spec.y, spec.z)
        spec = dr.select(dr.isfinite(spec.x) & dr.isfinite(spec.y) & dr.isfinite(spec.z), spec, 0.0)
        dr.eval(spec)  # one megakernel for all three channels (each block_sum would re-run it otherwise)
        out = [np.array(dr.block_sum(c, s), np.float64) / s for c in (spec.x, spec.y, spec.z)]
        return np.stack(out, axis=1)

    def _path_trace_scalar(self, loaded, cam, spp: int, seed: int, integrator) -> np.ndarray:
        K = np.asarray(cam.K, np.float64)
        if (abs(K[0, 0] - K[1, 1]) > 1e-9 * K[0, 0] or K[0, 1] != 0) and not self._warned_square:
            warnings.warn("scalar_rgb fallback: Mitsuba's perspective sensor has square pixels and no skew; the RGB "
                          "image uses fx for both axes (the G-buffer stays exact)", RuntimeWarning, stacklevel=3)
            self._warned_square = True
        sensor = mi.load_dict(perspective_sensor_dict(cam, spp))
        img = mi.render(loaded.mi_scene, sensor=sensor, integrator=integrator, spp=spp, seed=seed & 0xFFFFFFFF)
        return np.nan_to_num(np.array(img, np.float32)[..., :3], nan=0.0, posinf=0.0, neginf=0.0)


def _corner_rays(K: np.ndarray, distortion, W: int, H: int) -> tuple:
    """Unit-z ray components (x, y) through the (W + 1) x (H + 1) pixel corners of a distorted camera
    (`scenes.distortion.unproject`, exact to 1e-13), flattened row-major as mi.Float: the table the
    path tracer interpolates its jittered samples in (`_trace_pass`). Cached: a calibrated rig keeps
    one K and lens for every frame (the Newton solve costs ~0.1-0.2 s at 640x480)."""
    return _corner_rays_cached(np.ascontiguousarray(K, np.float64).tobytes(), tuple(float(c) for c in distortion),
                               int(W), int(H), mi.variant())


@functools.lru_cache(maxsize=4)
def _corner_rays_cached(K_bytes: bytes, distortion: tuple, W: int, H: int, variant: str) -> tuple:
    from scenes.distortion import unproject

    K = np.frombuffer(K_bytes, np.float64).reshape(3, 3)
    cu, cv = np.meshgrid(np.arange(W + 1, dtype=np.float64), np.arange(H + 1, dtype=np.float64))
    xy = unproject(np.stack([cu.ravel(), cv.ravel()], axis=1), K, distortion)
    return mi.Float(xy[:, 0].astype(np.float32)), mi.Float(xy[:, 1].astype(np.float32))


def perspective_sensor_dict(camera: Camera, spp: int, jitter: bool = True) -> dict:
    """A Mitsuba `perspective` sensor matching an OpenCV camera (used by the scalar fallback, which
    cannot trace rays it builds itself fast enough).

    Mitsuba cameras look along local +z with +y up and image x toward local -x, so
    to_world = T_world_cam @ diag(-1, -1, 1) (a 180-degree turn about z). The horizontal field of
    view comes from fx; the principal point enters as `principal_point_offset_x/y` in units of the
    film size, (W/2 - cx)/W and (H/2 - cy)/H (signs checked against our own rays in
    tests/datagen/test_renderer.py). Mitsuba has square pixels: when fy != fx, the vertical axis follows fx (error
    |fx/fy - 1| in the vertical scale; the caller warns).
    """
    W, H = int(camera.width), int(camera.height)
    K = np.asarray(camera.K, np.float64)
    fx, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    to_world = mi.ScalarTransform4f(np.asarray(camera.T_world_cam, np.float64) @ flip)
    sampler = {"type": "independent", "sample_count": int(spp)} if jitter else \
        {"type": "stratified", "sample_count": 1, "jitter": False}
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": math.degrees(2.0 * math.atan(W / (2.0 * fx))),
        "principal_point_offset_x": -(cx - W / 2.0) / W,
        "principal_point_offset_y": -(cy - H / 2.0) / H,
        "near_clip": float(min(camera.near, 1e-3)),
        "far_clip": float(camera.far),
        "to_world": to_world,
        "sampler": sampler,
        "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}, "pixel_format": "rgb",
                 "component_format": "float32"},
    }


_DEFAULT: Renderer | None = None


def default_renderer() -> Renderer:
    """The process-wide Renderer used by `render_frame` (created on first use)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Renderer()
    return _DEFAULT


def render_frame(scene: Scene, camera: int = 0, spp: int = 4, denoise: bool = True, seed: int = 0) -> Frame:
    """Render one frame with the process-wide `Renderer` (see `Renderer.render`)."""
    return default_renderer().render(scene, camera=camera, spp=spp, denoise=denoise, seed=seed)
