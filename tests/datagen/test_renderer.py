"""Mitsuba ground truth: exact depth and ids on an analytic scene, agreement with an independent
trimesh ray cast, determinism, pool reuse without recompiles, the scalar fallback, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.frame import pixel_rays
from scenes.geometry import camera_rays
from scenes.scene import Camera, Light, Material, Scene, Shape

W, H = 80, 60


def _look_down(pos, tilt_deg=0.0):
    """OpenCV camera at `pos` looking at -z world (image x = world x, image y = world -y), tilted
    about its x axis by tilt_deg."""
    a = np.radians(tilt_deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ Rx
    T[:3, 3] = pos
    return T


def _analytic_scene(box_center=(0.2, 0.1, 0.25), tilt=8.0, K=None) -> Scene:
    K = np.array([[71.0, 0.0, 37.3], [0.0, 74.5, 32.6], [0.0, 0.0, 1.0]]) if K is None else K
    floor = Material("grey", (0.5, 0.45, 0.4), 0.6, roughness=0.8)
    boxm = Material("green", (0.1, 0.5, 0.2), 0.3, roughness=0.4,
                    texture={"kind": "checker", "scale": 0.05, "albedo2": [0.8, 0.8, 0.8]})
    bp = np.eye(4)
    bp[:3, 3] = box_center
    light = np.eye(4)
    light[:3, :3] = np.diag([1.0, -1.0, -1.0])  # emits along -z (down)
    light[:3, 3] = (0.0, 0.0, 4.0)
    return Scene("analytic", 0,
                 [Shape("rectangle", np.eye(4), (30.0, 30.0, 0.0), floor, 1, 1),
                  Shape("box", bp, (0.4, 0.3, 0.5), boxm, 7, 9)],
                 [Light("area", light, (8.0, 8.0, 8.0), (1.0, 1.0)), Light("constant", np.eye(4), (0.3, 0.3, 0.3))],
                 [Camera("rgb", K, _look_down((0.1, -0.05, 3.0), tilt), W, H)])


def _analytic_truth(scene: Scene):
    """Planar depth and instance of the floor plane z = 0 and the axis-aligned box, per pixel centre."""
    cam = scene.cameras[0]
    T = cam.T_world_cam
    d = pixel_rays(cam.K, W, H) @ T[:3, :3].T  # camera z component of d is 1 -> t = planar depth
    c = T[:3, 3]
    t_plane = -c[2] / d[..., 2]
    box = scene.shapes[1]
    lo = box.pose[:3, 3] - np.asarray(box.size) / 2
    hi = box.pose[:3, 3] + np.asarray(box.size) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - c) / d, (hi - c) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit_box = (tmax >= tmin) & (tmax > 0)
    margin = np.minimum(np.abs(tmax - tmin), 1.0)  # how far inside the silhouette (for edge tolerance)
    return np.where(hit_box, tmin, t_plane), np.where(hit_box, 7, 1), hit_box, margin


@pytest.fixture(scope="module")
def renderer():
    from datagen.mitsuba.renderer import Renderer

    return Renderer(variant="llvm_ad_rgb")


def test_analytic_depth_instances_exact(renderer):
    scene = _analytic_scene()
    f = renderer.render(scene, spp=2, seed=3)
    z, inst, hit_box, _ = _analytic_truth(scene)
    assert f.depth.dtype == np.float32 and f.depth.shape == (H, W)
    err = np.abs(f.depth.astype(np.float64) - z)
    assert err.max() < 1e-4, f"max depth error {err.max():.2e} m"
    for r, c in ((0, 0), (0, W - 1), (H - 1, 0), (H - 1, W - 1)):
        assert abs(f.depth[r, c] - z[r, c]) < 1e-4
    assert 50 < hit_box.sum() < H * W - 50  # both objects visible
    np.testing.assert_array_equal(f.instance, inst)
    np.testing.assert_array_equal(f.semantic, np.where(hit_box, 9, 1))
    np.testing.assert_allclose(f.nir_reflectance, np.where(hit_box, 0.3, 0.6), atol=1e-6)
    # normals in the camera frame face the camera: floor normal is world +z
    R = scene.cameras[0].T_world_cam[:3, :3]
    floor_n = R.T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(f.normal[~hit_box], np.broadcast_to(floor_n, f.normal[~hit_box].shape), atol=1e-5)
    assert (f.normal[..., 2] < 0).all()
    assert f.rgb.dtype == np.uint8 and f.rgb.shape == (H, W, 3)
    assert f.rgb[hit_box].mean() != pytest.approx(f.rgb[~hit_box].mean(), abs=2)
    np.testing.assert_array_equal(f.K, scene.cameras[0].K)
    np.testing.assert_array_equal(f.T_world_cam, scene.cameras[0].T_world_cam)


def test_same_seed_bit_identical_and_pool_reuse_without_recompile(renderer):
    import drjit as dr

    a = _analytic_scene()
    b = _analytic_scene(box_center=(-0.3, 0.2, 0.25), tilt=-5.0)
    dr.set_flag(dr.JitFlag.KernelHistory, True)  # (Dr.Jit flags are part of the kernel cache key)
    try:
        fa = renderer.render(a, spp=2, seed=11)
        dr.kernel_history()
        # same structure, other content, camera and seed: must reuse every compiled kernel
        fb = renderer.render(b, spp=2, seed=5)
        misses = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit")]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert not renderer.last_timings["structure_built"]
    assert misses == [], f"{len(misses)} kernels compiled for a scene of an already loaded structure"
    zb, instb, _, _ = _analytic_truth(b)
    assert np.abs(fb.depth - zb).max() < 1e-4
    np.testing.assert_array_equal(fb.instance, instb)
    fa2 = renderer.render(a, spp=2, seed=11)
    for name in ("rgb", "depth", "normal", "instance", "semantic", "nir_reflectance"):
        np.testing.assert_array_equal(getattr(fa, name), getattr(fa2, name), err_msg=name)
    fa3 = renderer.render(a, spp=2, seed=12)
    assert not np.array_equal(fa.rgb, fa3.rgb)  # the seed drives the path-traced samples


def test_frame_independent_of_pool_capacity(renderer):
    """Sample i must not depend on what a worker rendered before: the same scene rendered into a
    larger, already loaded pool (more parked shapes and emitters) gives bit-identical arrays."""
    from datagen.mitsuba.renderer import Renderer

    a = _analytic_scene()
    big = _analytic_scene()
    for k in range(8):  # 10 shapes: a 16-slot pool, which an 8-slot scene still reuses
        pose = np.eye(4)
        pose[:3, 3] = (-1.5 + 0.15 * k, 1.2, 0.05)
        big.shapes.append(Shape("box", pose, (0.1, 0.1, 0.1), a.shapes[1].material, 100 + k, 9))
    big.lights += [Light("area", a.lights[0].pose, (1.0, 1.0, 1.0), (0.5, 0.5))] * 2
    fa = renderer.render(a, spp=2, seed=21)
    other = Renderer(variant="llvm_ad_rgb")
    other.render(big, spp=1, denoise=False)
    fb = other.render(a, spp=2, seed=21)
    assert not other.last_timings["structure_built"]  # reused the bigger pool
    for name in ("rgb", "depth", "normal", "instance", "semantic", "nir_reflectance"):
        np.testing.assert_array_equal(getattr(fa, name), getattr(fb, name), err_msg=name)


def test_raycaster_survives_pool_reuse_and_looks_through_light_panels(renderer):
    a = _analytic_scene()
    fa = renderer.render(a, spp=1, denoise=False)
    renderer.render(_analytic_scene(box_center=(-1.0, -1.0, 0.25)), spp=1, denoise=False)
    # a ray straight down onto the box top (z = 0.5) from above the area light at z = 4
    origins = np.array([[0.2, 0.1, 5.0], [5.0, 5.0, 1.0], [0.0, 0.0, 1.0]])
    dirs = np.array([[0.0, 0.0, -2.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])  # unnormalized on purpose
    hits = fa.raycaster.cast(origins, dirs)
    np.testing.assert_allclose(hits.range, [4.5, 1.0, 0.0], atol=2e-4)
    np.testing.assert_array_equal(hits.hit, [True, True, False])
    np.testing.assert_array_equal(hits.instance, [7, 1, 0])
    np.testing.assert_array_equal(hits.semantic, [9, 1, 0])
    np.testing.assert_allclose(hits.nir_reflectance, [0.3, 0.6, 0.0], atol=1e-6)
    np.testing.assert_allclose(hits.normal, [[0, 0, 1], [0, 0, 1], [0, 0, 0]], atol=1e-6)
    with pytest.raises(ValueError, match="directions"):
        fa.raycaster.cast(origins, dirs[:, :2])
    with pytest.raises(ValueError, match="zero length"):
        fa.raycaster.cast(origins, np.zeros((3, 3)))


def test_one_origin_bundle_is_cast_coherently_with_the_same_hits(renderer, monkeypatch):
    """Rays sharing one origin ((3,) or a stride-0 broadcast, as the ToF passes them) take Embree's coherent
    path, others the incoherent one; both give identical hits. Non-finite input is still rejected."""
    from datagen.mitsuba import raycaster

    scene = _analytic_scene()
    f = renderer.render(scene, spp=1, denoise=False)
    cam = scene.cameras[0]
    o, d = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height)
    d = d * np.linspace(0.5, 3.0, len(d))[:, None]  # unnormalized: the caster normalizes
    seen = []
    real = raycaster.intersect
    monkeypatch.setattr(raycaster, "intersect", lambda *a, **k: seen.append(k["coherent"]) or real(*a, **k))
    bundle = f.raycaster.cast(np.broadcast_to(o, d.shape), d)
    single = f.raycaster.cast(o, d)
    each = f.raycaster.cast(np.array(np.broadcast_to(o, d.shape)), d)
    assert seen == [True, True, False]
    assert bundle.hit.mean() > 0.5
    for name in ("range", "hit", "instance", "semantic", "normal", "nir_reflectance"):
        for other in (single, each):
            np.testing.assert_array_equal(getattr(bundle, name), getattr(other, name), err_msg=name)
    bad = d.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        f.raycaster.cast(o, bad)
    with pytest.raises(ValueError, match="NaN or inf"):
        f.raycaster.cast(np.array([0.0, np.inf, 1.0]), d)


def test_sphere_cylinder_and_mesh_against_trimesh(renderer):
    from scenes.raycast import TrimeshRayCaster

    m = Material("m", (0.4, 0.4, 0.4), 0.5, texture={"kind": "noise", "scale": 0.05, "albedo2": [0.2, 0.2, 0.2],
                                                     "seed": 4})
    pose = np.eye(4)
    sp = pose.copy()
    sp[:3, 3] = (-0.4, 0.0, 0.3)
    cy = pose.copy()
    cy[:3, 3] = (0.4, 0.1, 0.25)
    me = pose.copy()
    me[:3, 3] = (0.0, -0.45, 0.0)
    verts = np.array([[0, 0, 0.4], [0.3, 0, 0.1], [0, 0.25, 0.1], [-0.3, 0, 0.1], [0, -0.25, 0.1]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    scene = Scene("prims", 0, [Shape("rectangle", pose, (10.0, 10.0, 0.0), m, 1, 1),
                               Shape("sphere", sp, (0.3, 0.3, 0.3), m, 2, 19),
                               Shape("cylinder", cy, (0.2, 0.2, 0.5), m, 3, 26),
                               Shape("mesh", me, (1.0, 1.0, 1.0), m, 4, 10, vertices=verts, faces=faces)],
                  [Light("constant", pose, (1.0, 1.0, 1.0))],
                  [Camera("rgb", np.array([[60.0, 0, 40], [0, 60.0, 30], [0, 0, 1]]), _look_down((0, 0, 2.5), 3.0),
                          W, H)])
    f = renderer.render(scene, spp=1, denoise=False)
    ref = TrimeshRayCaster(scene).frame(0)
    both = (f.depth > 0) & (ref.depth > 0)
    assert set(np.unique(f.instance)) == {1, 2, 3, 4}
    close = np.abs(f.depth - ref.depth)[both] < 1e-3
    assert close.mean() > 0.99, f"only {close.mean():.4f} of pixels within 1 mm"
    assert (f.instance == ref.instance).mean() > 0.99


def test_perspective_sensor_matches_own_rays():
    """The scalar fallback's Mitsuba sensor (fov, principal point offset, flipped axes) shoots the
    same rays through pixel centres as our K-based rays."""
    import mitsuba as mi

    from datagen.mitsuba.renderer import perspective_sensor_dict
    from scenes.geometry import camera_rays

    mi.set_variant("llvm_ad_rgb")
    cam = Camera("c", np.array([[70.0, 0, 35.3], [0, 70.0, 33.1], [0, 0, 1]]), _look_down((0.3, 0.2, 2.0), 20.0), W, H)
    sensor = mi.load_dict(perspective_sensor_dict(cam, 1))
    _, d = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height)
    idx = np.arange(W * H)
    uv = mi.Point2f(mi.Float((idx % W + 0.5) / W), mi.Float((idx // W + 0.5) / H))
    ray, _ = sensor.sample_ray(0.0, 0.5, uv, mi.Point2f(0.5))
    md = np.stack([np.array(ray.d.x), np.array(ray.d.y), np.array(ray.d.z)], axis=1)
    assert np.abs(md - d).max() < 1e-5


def test_scalar_fallback_matches_llvm(renderer):
    from datagen.mitsuba.renderer import Renderer

    scene = _analytic_scene(K=np.array([[71.0, 0.0, 37.3], [0.0, 71.0, 32.6], [0.0, 0.0, 1.0]]))
    fl = renderer.render(scene, spp=4, denoise=False)
    scalar = Renderer(variant="scalar_rgb")
    try:
        fs = scalar.render(scene, spp=4, denoise=False)
    finally:
        import mitsuba as mi

        mi.set_variant("llvm_ad_rgb")
    z, inst, _, _ = _analytic_truth(scene)
    assert np.abs(fs.depth - z).max() < 1e-4
    np.testing.assert_array_equal(fs.instance, inst)
    np.testing.assert_allclose(fs.normal, fl.normal, atol=1e-5)
    # same camera model: per-object mean colour agrees (independent noise at 4 spp)
    for label in (1, 7):
        m = inst == label
        assert np.abs(fs.rgb[m].mean(0).astype(float) - fl.rgb[m].mean(0)).max() < 12


def test_bad_input_is_rejected(renderer):
    scene = _analytic_scene()
    with pytest.raises(ValueError, match="camera"):
        renderer.render(scene, camera=1)
    with pytest.raises(ValueError, match="spp"):
        renderer.render(scene, spp=0)
    with pytest.raises(ValueError, match="seed"):
        renderer.render(scene, seed=-1)
    bad = _analytic_scene()
    bad.shapes[1].kind = "torus"
    with pytest.raises(ValueError, match="torus"):
        renderer.render(bad)
    dup = _analytic_scene()
    dup.shapes[1].instance_id = 1
    with pytest.raises(ValueError, match="unique"):
        renderer.render(dup)
    from datagen.mitsuba.renderer import Renderer

    with pytest.raises(ValueError, match="variant"):
        Renderer(variant="llvm_ad_spectral_polarized_nope")


def test_texture_tiles_are_periodic():
    from datagen.mitsuba.constants import TEXTURE_RES
    from scenes.materials import bake_tile

    for tex in ({"kind": "checker", "scale": 0.03, "albedo2": [1.0, 1.0, 1.0]},
                {"kind": "stripes", "scale": 0.004, "albedo2": [1.0, 1.0, 1.0]},
                {"kind": "noise", "scale": 0.05, "albedo2": [1.0, 1.0, 1.0], "seed": 3}):
        tile = bake_tile(Material("t", (0.0, 0.0, 0.0), 0.5, texture=tex), TEXTURE_RES)
        assert tile.shape == (TEXTURE_RES, TEXTURE_RES, 3)
        assert tile.min() >= 0 and tile.max() <= 1 and tile.std() > 0.01
        # wrapping across the tile border changes the pattern no more than one step inside it
        inner = np.abs(np.diff(tile, axis=1)).max()
        assert np.abs(tile[:, 0] - tile[:, -1]).max() <= inner + 1e-6


def test_generated_warehouse_black_matches_trimesh_raycast(renderer):
    import scenes
    from scenes.raycast import TrimeshRayCaster

    scene = scenes.generate("warehouse_black", 3, width=160, height=120)
    f = renderer.render(scene, spp=1, denoise=False)
    ref = TrimeshRayCaster(scene).frame(0)
    both = (f.depth > 0) & (ref.depth > 0)
    assert both.mean() > 0.9
    close = np.abs(f.depth - ref.depth)[both] < 1e-3
    assert close.mean() >= 0.999, f"only {close.mean():.5f} of pixels within 1 mm"
    # instance ids agree except on coplanar overlaps (e.g. touching deck boards), where both casters
    # hit at the same depth and either surface is a valid answer
    agree = f.instance == ref.instance
    assert agree[both].mean() > 0.95
    assert (np.abs(f.depth - ref.depth)[both & ~agree] < 1e-4).all()
    assert f.raycaster is not None and f.rig.keys() == scene.rig.keys()


def test_every_scene_renders_small(renderer):
    import scenes

    for name in scenes.names():
        scene = scenes.generate(name, 0, width=48, height=36)
        f = renderer.render(scene, spp=1, denoise=False)
        assert f.depth.shape == (36, 48)
        assert (f.depth > 0).mean() > 0.2, name  # the camera sees the scene (sky may fill the rest)
        assert np.isfinite(f.depth).all() and (f.depth >= 0).all()
        assert (f.instance[f.depth > 0] > 0).all() and (f.instance[f.depth == 0] == 0).all()


def test_no_roulette_renders_the_same_expected_image_with_less_noise(renderer):
    """roulette=False (references) is unbiased against the frame's integrator: the same mean
    radiance; and it is the other integrator (no path stops early), so it is less noisy per sample
    in a room lit by interreflection."""
    import scenes

    scene = scenes.generate("indoor_room", 3, width=40, height=30)
    rgb = {}  # roulette -> the 8-bit images of two seeds
    for roulette in (True, False):
        rgb[roulette] = [renderer.render(scene, spp=64, denoise=False, seed=seed, roulette=roulette).rgb.astype(float)
                         for seed in (1, 2)]
    mean_rr, mean_full = (np.mean(rgb[k]) for k in (True, False))
    assert abs(mean_full - mean_rr) < 0.03 * mean_rr
    noise = {k: np.mean((rgb[k][0] - rgb[k][1]) ** 2) for k in rgb}
    assert noise[False] < noise[True]


def test_render_frame_is_lazy_export():
    import subprocess
    import sys

    code = "import sys, datagen; assert 'mitsuba' not in sys.modules; f = datagen.render_frame; print(f.__module__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "datagen.mitsuba.renderer"


def test_drjit_cache_dir_set_when_home_is_unset(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k not in ("HOME", "DRJIT_CACHE_DIR")}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])
    code = "import os, datagen.mitsuba; print(os.environ.get('DRJIT_CACHE_DIR', ''))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() and os.path.isdir(out.stdout.strip())


def test_missing_llvm_falls_back_to_scalar_with_warning(monkeypatch):
    import mitsuba as mi

    import datagen.mitsuba as backend

    monkeypatch.setattr(backend, "_llvm_works", lambda: "simulated: libLLVM not found")
    try:
        with pytest.warns(RuntimeWarning, match="scalar_rgb"):
            assert backend.select_variant(None) == "scalar_rgb"
        assert mi.variant() == "scalar_rgb"
    finally:
        mi.set_variant("llvm_ad_rgb")


def test_denoiser_removes_noise_and_matches_pyoidn():
    import pyoidn

    from datagen.mitsuba.denoise import Denoiser

    rng = np.random.default_rng(0)
    clean = np.full((60, 80, 3), 0.4, np.float32)
    clean[:, 40:] = 0.1  # an edge the guides explain
    noisy = (clean * rng.gamma(2.0, 0.5, clean.shape)).astype(np.float32)  # mean-preserving noise
    albedo = np.where(clean > 0.2, 0.8, 0.2).astype(np.float32)
    normal = np.broadcast_to(np.array([0, 0, 1], np.float32), clean.shape).copy()
    out = Denoiser(threads=1)(noisy, albedo, normal, quality="fast")
    assert np.abs(out - clean).mean() < 0.3 * np.abs(noisy - clean).mean()
    ref = pyoidn.denoise(noisy, albedo, normal, hdr=True, clean_aux=True, quality="fast")
    np.testing.assert_allclose(out, ref, atol=1e-6)
    with pytest.raises(ValueError, match="quality"):
        Denoiser()(noisy, quality="best")


def test_structure_policy_grows_by_union_and_shrinks_only_when_oversized():
    from datagen.mitsuba.pool import StructureKey, choose_structure

    cur = StructureKey(64, 0, 16, 4, 0, 0, 1)
    tgt = StructureKey(16, 8, 0, 2, 2, 0, 1)
    assert choose_structure(cur, tgt) == StructureKey(64, 8, 16, 4, 2, 0, 1)
    assert choose_structure(None, tgt) == tgt
    assert not StructureKey(64, 0, 0, 4, 0, 0, 1).wasteful_for(StructureKey(16, 0, 0, 1, 0, 0, 1))
    assert StructureKey(256, 0, 0, 4, 0, 0, 1).wasteful_for(StructureKey(32, 0, 0, 1, 0, 0, 1))
    assert choose_structure(StructureKey(512, 0, 0, 1, 0, 0, 1), tgt) == tgt
    assert StructureKey(64, 8, 16, 4, 2, 0, 1).fits(StructureKey(60, 3, 16, 3, 1, 0, 1))
    assert not StructureKey(64, 8, 16, 4, 2, 0, 1).fits(StructureKey(10, 0, 0, 0, 3, 0, 1))


# -- a camera with Brown-Conrady lens distortion (scenes.Camera.distortion) ----------------------------
LENS = (-0.32, 0.11, 0.0015, -0.001, -0.015)  # strong barrel: ~6 px at the corners of this 80x60 image


def _lensed_scene(distortion=LENS, box_center=(0.9, 0.7, 0.25)) -> Scene:
    """The analytic scene, box near a corner (where distortion moves it most), flat constant light."""
    sc = _analytic_scene(box_center=box_center)
    sc.lights = [Light("constant", np.eye(4), (1.0, 1.0, 1.0))]
    cam = sc.cameras[0]
    sc.cameras[0] = Camera(cam.name, cam.K, cam.T_world_cam, W, H, distortion=tuple(distortion))
    sc.shapes[1].material = Material("green", (0.05, 0.6, 0.1), 0.3, roughness=0.9)
    return sc


def test_distorted_camera_gbuffer_matches_trimesh_through_the_same_rays(renderer):
    from scenes.raycast import TrimeshRayCaster

    scene = _lensed_scene()
    scene.cameras[0].validate()
    f = renderer.render(scene, spp=1, denoise=False)
    ref = TrimeshRayCaster(scene).frame(0)  # casts scenes.geometry.pixel_rays(K, W, H, distortion)
    assert f.distortion == LENS and ref.distortion == LENS
    both = (f.depth > 0) & (ref.depth > 0)
    assert both.mean() > 0.99
    err = np.abs(f.depth.astype(np.float64) - ref.depth)[both]
    assert (err < 1e-3).mean() >= 0.999 and np.median(err) < 1e-4, (err.max(), np.median(err))
    assert (f.instance == ref.instance).mean() > 0.99
    # the lens moves what each pixel sees: the pinhole G-buffer of the same camera differs
    pin = renderer.render(_lensed_scene(()), spp=1, denoise=False)
    assert (pin.instance != f.instance).sum() > 20


def _green(rgb: np.ndarray) -> np.ndarray:
    c = rgb.astype(np.int32)
    return (c[..., 1] - c[..., 0]) > 40


def test_distorted_rgb_is_registered_with_its_gbuffer_and_compiles_once(renderer):
    """The path-traced samples go through the same lens as the G-buffer: the green box's pixels in RGB
    are its pixels in the instance map. A second lens reuses every compiled kernel."""
    import cv2
    import drjit as dr

    def inner(mask):
        return cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)

    pin = renderer.render(_lensed_scene(()), spp=8, denoise=False, seed=2)
    f = renderer.render(_lensed_scene(), spp=8, denoise=False, seed=2)
    box = f.instance == 7
    assert 40 < box.sum() < box.size - 40
    g = _green(f.rgb)
    assert g[inner(box)].mean() > 0.98 and (~g[inner(~box)]).mean() > 0.98
    wrong = _green(pin.rgb) != box  # a pinhole RGB against the lensed G-buffer: misregistered
    assert wrong.sum() > 2 * (g != box).sum()
    # later frames of a lensed camera, with another lens, scene content and seed: no new kernel (the
    # first lensed frames after pinhole ones may compile a variant once; Dr.Jit caches it on disk)
    renderer.render(_lensed_scene((-0.25, 0.07, 0.0, 0.001, 0.0), box_center=(0.2, -0.5, 0.25)), spp=8,
                    denoise=False, seed=4)
    other = (-0.2, 0.05, -0.001, 0.002, 0.0)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        f2 = renderer.render(_lensed_scene(other, box_center=(-0.8, -0.6, 0.25)), spp=8, denoise=False, seed=3)
        misses = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit")]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert misses == [], f"{len(misses)} kernels compiled for a second lens"
    g2, box2 = _green(f2.rgb), f2.instance == 7
    assert g2[inner(box2)].mean() > 0.98 and (~g2[inner(~box2)]).mean() > 0.98


def test_scalar_fallback_refuses_a_distorted_camera():
    from datagen.mitsuba.renderer import Renderer

    scalar = Renderer(variant="scalar_rgb")
    try:
        with pytest.raises(ValueError, match="lens distortion.*scalar_rgb"):
            scalar.render(_lensed_scene(), spp=1, denoise=False)
    finally:
        import mitsuba as mi

        mi.set_variant("llvm_ad_rgb")
