"""Multipath traced by the renderer (`multipath: traced`) in an analytic two-plane corner: the bias has the
right sign (longer paths, later phase: the range reads long), grows as the corner closes, and is zero on a
plane; the image-space estimate beside it."""

from __future__ import annotations

import numpy as np
import pytest

import sensors
from scenes.scene import Camera, Light, Material, Scene, Shape

W, H = 64, 48
K = np.array([[54.0, 0.0, 32.0], [0.0, 54.0, 24.0], [0.0, 0.0, 1.0]])
TOF = dict(modulation_mhz=(100.0, 80.0), mixed_pixels=False, amplitude_noise_rel=0.0, exposure=20.0, specular=False,
           filters=("low_amplitude", "range"), range_max_m=7.0, amplitude_min=1e-4, sigma0_m=1e-4)


def corner(opening_deg: float, d: float = 1.5) -> Scene:
    """Two 4 x 4 m walls meeting along the vertical line through the origin, opening_deg apart, seen from
    d metres along the bisector (180 deg: one plane)."""
    half = np.radians(opening_deg) / 2
    mat = Material("wall", (0.7, 0.7, 0.7), 0.7, roughness=0.9)
    shapes = []
    for i, sign in enumerate((1.0, -1.0)):
        u = np.array([sign * np.sin(half), -np.cos(half), 0.0])  # along the wall, away from the edge
        T = np.eye(4)
        T[:3, 0], T[:3, 1] = u, (0.0, 0.0, 1.0)
        T[:3, 2] = np.cross(u, T[:3, 1])
        if T[:3, 2] @ np.array([0.0, -1.0, 0.0]) < 0:  # face the camera
            T[:3, 1] = (0.0, 0.0, -1.0)
            T[:3, 2] = np.cross(u, T[:3, 1])
        T[:3, 3] = 2.0 * u
        shapes.append(Shape("rectangle", T, (4.0, 4.0, 0.0), mat, i + 1, 1))
    cam = np.eye(4)
    cam[:3, :3] = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # looking along +y at the edge
    cam[:3, 3] = (0.0, -d, 0.0)
    return Scene("corner", 0, shapes, [Light("constant", np.eye(4), (0.3, 0.3, 0.3))], [Camera("rgb", K, cam, W, H)])


@pytest.fixture(scope="module")
def renderer():
    from datagen.mitsuba.renderer import Renderer

    return Renderer(variant="llvm_ad_rgb")


def _bias(renderer, opening: float, **kw) -> tuple[float, float]:
    f = renderer.render(corner(opening), spp=1, denoise=False)
    s = sensors.make("tof", **TOF, **kw)
    f.passes = renderer.render_passes(f, s.passes(f), seed=0)
    raw = s(f, np.random.default_rng(0))
    ok = (raw.depth > 0) & (f.depth > 0)
    ok[:, :6] = ok[:, -6:] = False
    err = raw.depth - f.depth
    edge = ok.copy()
    edge[:, : W // 2 - 6] = edge[:, W // 2 + 6:] = False  # the 12 columns around the corner's edge
    return float(np.median(err[ok])), float(np.median(err[edge]))


def test_traced_multipath_reads_long_and_grows_as_the_corner_closes(renderer):
    traced = {a: _bias(renderer, a, multipath="traced", multipath_spp=16, multipath_stride=2, multipath_bias_m=0.0)
              for a in (60.0, 90.0, 120.0, 180.0)}
    whole = [traced[a][0] for a in (60.0, 90.0, 120.0)]
    assert all(b > 0.002 for b in whole)  # longer paths arrive later: the range reads long
    assert whole[0] > whole[1] > whole[2]  # more of the other wall is in view as the corner closes
    assert abs(traced[180.0][0]) < 1e-4 and abs(traced[180.0][1]) < 1e-4  # a plane sees no other surface
    # the image-space estimate (the fallback) only sees the edge's neighbourhood, and with 1 cm at most
    est = _bias(renderer, 90.0, multipath_bias_m=0.01)
    assert est[0] == pytest.approx(0.0, abs=1e-3) and 0 <= est[1] <= 0.01
    assert traced[90.0][1] > est[1]


def test_without_the_pass_the_estimate_stands_in(renderer):
    f = renderer.render(corner(90.0), spp=1, denoise=False)
    s = sensors.make("tof", **TOF, multipath="traced", multipath_bias_m=0.01)
    est = sensors.make("tof", **TOF, multipath_bias_m=0.01)
    np.testing.assert_array_equal(s(f, np.random.default_rng(0)).depth, est(f, np.random.default_rng(0)).depth)
    with pytest.raises(sensors.SensorConfigError, match="traced"):
        sensors.make("tof", multipath="traced")  # no modulation frequencies
