"""Sensor passes rendered by the Mitsuba backend: the ambient pass against closed forms, its key, its
reproducibility, and a sample that asks for it."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.frame import SensorPass
from scenes.scene import Camera, Light, Material, Scene, Shape

W, H = 48, 36
K = np.array([[40.0, 0.0, 24.0], [0.0, 40.0, 18.0], [0.0, 0.0, 1.0]])


def _look_down(pos):
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = pos
    return T


def _sun(elevation_deg: float, nir=(0.9, 0.4)):
    """A directional light travelling downward at `elevation_deg` above the horizon, along +x."""
    e = np.radians(elevation_deg)
    z = np.array([np.cos(e), 0.0, -np.sin(e)])  # travel direction
    x = np.array([0.0, 1.0, 0.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    return Light("directional", T, (3.0, 3.0, 3.0), nir=nir)


def _floor_scene(lights, box=False):
    floor = Material("grey", (0.5, 0.5, 0.5), 0.3, roughness=0.9)
    shapes = [Shape("rectangle", np.eye(4), (40.0, 40.0, 0.0), floor, 1, 1)]
    if box:
        bp = np.eye(4)
        bp[:3, 3] = (0.0, 0.0, 0.5)
        shapes.append(Shape("box", bp, (0.4, 0.4, 1.0), Material("w", (0.8, 0.8, 0.8), 0.8), 2, 2))
    return Scene("passes", 0, shapes, lights, [Camera("rgb", K, _look_down((0.0, 0.0, 2.0)), W, H)])


@pytest.fixture(scope="module")
def renderer():
    from datagen.mitsuba.renderer import Renderer

    return Renderer(variant="llvm_ad_rgb")


def _request(frame, **kw):
    return SensorPass.make("ambient", frame.K, frame.width, frame.height, frame.T_world_cam, **kw)


def test_sunlit_floor_is_rho_e_cos_over_pi_and_the_shadow_is_dark(renderer):
    scene = _floor_scene([_sun(50.0)], box=True)
    frame = renderer.render(scene, spp=1, denoise=False)
    req = _request(frame, wavelength_nm=940.0, spp=1)
    L = renderer.render_passes(frame, [req], seed=3)[req]
    assert L.shape == (H, W) and L.dtype == np.float32
    floor = frame.instance == 1
    expect = 0.4 * np.sin(np.radians(50.0)) / np.pi  # E / pi (the sensor multiplies by its reflectance)
    lit = floor & (L > 0)
    np.testing.assert_allclose(L[lit], expect, rtol=1e-4)
    # the box (1 m tall, 0.4 m wide) shades the floor on the side away from the sun (+x: image right)
    shadow = floor & (L == 0)
    assert shadow.sum() > 20
    cols = np.nonzero(shadow)[1]
    assert np.median(cols) > W / 2
    # the 850 nm band reads the light's other entry
    req850 = _request(frame, wavelength_nm=850.0, spp=1)
    L850 = renderer.render_passes(frame, [req850], seed=3)[req850]
    np.testing.assert_allclose(L850[lit], expect * 0.9 / 0.4, rtol=1e-4)


def test_open_sky_gives_rho_times_its_radiance(renderer):
    sky = Light("constant", np.eye(4), (0.5, 0.5, 0.5), nir=(0.02, 0.01))
    frame = renderer.render(_floor_scene([sky]), spp=1, denoise=False)
    req = _request(frame, spp=8)
    L = renderer.render_passes(frame, [req], seed=0)[req]
    # nothing above the floor: every hemisphere ray escapes, E = pi L_sky, E / pi = L_sky exactly
    np.testing.assert_allclose(L[frame.instance == 1], 0.01, rtol=1e-5)


def test_area_panel_matches_its_form_factor(renderer):
    """A square panel 1 m above the floor point under its centre: E = L_e F pi with the form factor of a
    square of half-side a at height h (parallel planes, point on axis)."""
    a, h, Le = 0.3, 1.0, 0.05
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # emits downward
    T[:3, 3] = (0.0, 0.0, h)
    panel = Light("area", T, (5.0, 5.0, 5.0), (2 * a, 2 * a), nir=(0.0, Le))
    frame = renderer.render(_floor_scene([panel]), spp=1, denoise=False)
    req = _request(frame, spp=64)
    L = renderer.render_passes(frame, [req], seed=1)[req]
    x = a / np.sqrt(a * a + h * h)
    # irradiance at distance h below the centre of a 2a x 2a Lambertian emitter (exact):
    # E = 4 L_e [a / sqrt(a^2 + h^2)] atan(a / sqrt(a^2 + h^2))
    E = 4 * Le * x * np.arctan(x)
    centre = L[H // 2 - 1:H // 2 + 1, W // 2 - 1:W // 2 + 1]
    np.testing.assert_allclose(centre.mean(), E / np.pi, rtol=0.06)


def test_pass_is_reproducible_per_seed_and_zero_without_nir(renderer):
    sky = Light("constant", np.eye(4), (0.5, 0.5, 0.5), nir=(0.02, 0.01))
    frame = renderer.render(_floor_scene([sky], box=True), spp=1, denoise=False)
    req = _request(frame, spp=2)
    a = renderer.render_passes(frame, [req], seed=5)[req]
    b = renderer.render_passes(frame, [req], seed=5)[req]
    c = renderer.render_passes(frame, [req], seed=6)[req]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    dark = renderer.render(_floor_scene([Light("constant", np.eye(4), (0.5, 0.5, 0.5))]), spp=1, denoise=False)
    req2 = _request(dark, spp=2)
    assert not renderer.render_passes(dark, [req2])[req2].any()  # a light without `nir` emits nothing there


def test_camera0_pass_reuses_the_gbuffer_and_equals_the_cast_one(renderer):
    """A pass on camera 0's grid and pose takes its surface points from the frame's G-buffer; the same
    request from a frame-less call casts them: the same image (up to float rounding at shadow edges)."""
    from datagen.mitsuba.passes import render_ambient

    scene = _floor_scene([_sun(40.0), Light("constant", np.eye(4), (0.5, 0.5, 0.5), nir=(0.02, 0.01))], box=True)
    frame = renderer.render(scene, spp=1, denoise=False)
    req = _request(frame, spp=2)
    loaded = frame.raycaster.loaded()
    a = render_ambient(loaded, scene, req, 4, frame)
    b = render_ambient(loaded, scene, req, 4, None)
    close = np.isclose(a, b, rtol=1e-4, atol=1e-7)
    assert close.mean() > 0.99


def test_a_strided_pass_samples_the_block_centres(renderer):
    scene = _floor_scene([_sun(50.0)], box=True)
    frame = renderer.render(scene, spp=1, denoise=False)
    full_req, half_req = _request(frame, spp=1), _request(frame, spp=1, stride=2)
    out = renderer.render_passes(frame, [full_req, half_req], seed=3)
    assert out[half_req].shape == half_req.shape == (H // 2, W // 2)
    rows, cols = half_req.sample_pixels()
    np.testing.assert_array_equal(out[half_req], out[full_req][np.ix_(rows, cols)])
    assert half_req.spread(out[half_req]).shape == (H, W)


def test_the_scalar_fallback_renders_no_pass_and_says_so():
    import mitsuba as mi

    from datagen.mitsuba.renderer import Renderer

    scalar = Renderer(variant="scalar_rgb")
    try:
        frame = scalar.render(_floor_scene([_sun(50.0)]), spp=1, denoise=False)
        with pytest.warns(RuntimeWarning, match="no sensor passes"):
            assert scalar.render_passes(frame, [_request(frame)]) == {}
    finally:
        mi.set_variant("llvm_ad_rgb")
