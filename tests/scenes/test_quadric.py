"""scenes.quadric: exact ray hits on spheres and closed cylinders (posed, scaled), and the circumscribed
proxies of scenes.mesh enclose the analytic surface (so every ray that meets the shape meets its proxy)."""

from __future__ import annotations

import numpy as np
import pytest

from scenes import quadric
from scenes.mesh import proxy_mesh_data
from scenes.scene import Material, Shape
from scenes.transforms import pose, rot_x, rot_z

MAT = Material("m", (0.5, 0.5, 0.5), 0.5)


def _shape(kind, T, r=0.3, h=1.2):
    return Shape(kind, T, (r, r, h if kind == "cylinder" else r), MAT, 1, 1, name=kind)


def _cast(shape, o, d):
    inv = np.linalg.inv(np.asarray(shape.pose, np.float64))
    n = len(d)
    kind = np.full(n, quadric.SPHERE if shape.kind == "sphere" else quadric.CYLINDER)
    return quadric.intersect(kind, np.broadcast_to(inv[:3, :3], (n, 3, 3)), np.broadcast_to(inv[:3, 3], (n, 3)),
                             np.full(n, shape.size[0]), np.full(n, shape.size[2] / 2), o, d)


def test_sphere_hits_match_the_closed_form():
    T = pose((0.4, -1.0, 2.0), rot_z(0.7) @ rot_x(0.3))
    s = _shape("sphere", T, r=0.5)
    rng = np.random.default_rng(0)
    o = rng.uniform(-4, 4, (2000, 3)) + np.array([0.4, -1.0, 8.0])
    target = np.array([0.4, -1.0, 2.0]) + rng.uniform(-0.7, 0.7, (2000, 3))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, n = _cast(s, o, d)
    # closed form for a unit direction: t = -b - sqrt(b^2 - c), b = d.(o - c), c = |o - c|^2 - r^2
    oc = o - np.array([0.4, -1.0, 2.0])
    b = np.einsum("ij,ij->i", d, oc)
    disc = b * b - (np.einsum("ij,ij->i", oc, oc) - 0.25)
    hit = disc >= 0
    assert 0.2 < hit.mean() < 0.9
    np.testing.assert_array_equal(np.isfinite(t), hit)
    np.testing.assert_allclose(t[hit], -b[hit] - np.sqrt(disc[hit]), rtol=0, atol=1e-12)
    p = o[hit] + t[hit, None] * d[hit]
    np.testing.assert_allclose(n[hit], (p - [0.4, -1.0, 2.0]) / 0.5, atol=1e-9)


def test_closed_cylinder_side_caps_and_misses():
    T = pose((1.0, 2.0, 0.6))  # axis along world z, from z = 0 to z = 1.2, radius 0.3
    s = _shape("cylinder", T)
    o = np.array([[1.0, 0.0, 0.6],  # side, from -y: hits y = 2 - 0.3
                  [1.1, 2.05, 5.0],  # from above: top cap at z = 1.2
                  [1.0, 2.0, -3.0],  # from below: bottom cap at z = 0
                  [1.0, 0.0, 1.3],  # passes above the top
                  [1.0, 0.0, 0.6]])
    d = np.array([[0, 1, 0], [0, 0, -1], [0, 0, 1], [0, 1, 0], [1, 0, 0]], np.float64)
    t, n = _cast(s, o, d)
    np.testing.assert_allclose(t[:3], [1.7, 3.8, 3.0], atol=1e-12)
    np.testing.assert_allclose(n[:3], [[0, -1, 0], [0, 0, 1], [0, 0, -1]], atol=1e-12)
    assert np.isinf(t[3:]).all()
    # a ray through the rim region enters through the cap, not the (too high) side
    t, n = _cast(s, np.array([[1.0, 2.0 - 0.29, 2.0]]), np.array([[0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(t, [0.8], atol=1e-12)


@pytest.mark.parametrize("kind", ["sphere", "cylinder"])
def test_proxy_encloses_the_analytic_shape(kind):
    s = _shape(kind, pose((0.2, -0.1, 0.9), rot_x(0.4) @ rot_z(1.1)))
    m = proxy_mesh_data(s)
    tri = m.positions[m.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    rng = np.random.default_rng(1)
    T = np.asarray(s.pose, np.float64)
    if kind == "sphere":
        q = rng.standard_normal((5000, 3))
        q *= 0.3 / np.linalg.norm(q, axis=1, keepdims=True)
    else:
        a = rng.uniform(0, 2 * np.pi, 5000)
        q = np.stack([0.3 * np.cos(a), 0.3 * np.sin(a), rng.uniform(-0.6, 0.6, 5000)], axis=1)
    p = q @ T[:3, :3].T + T[:3, 3]
    # every surface point lies behind (inside) every outward face plane of the convex proxy
    side = np.einsum("fi,pfi->pf", fn, p[:, None, :] - tri[None, :, 0])
    assert side.max() < 1e-9
    # and the proxy is tight: its corners are within 0.5 % of r of the surface
    corner = (m.positions - T[:3, 3]) @ T[:3, :3]
    radial = np.linalg.norm(corner if kind == "sphere" else corner[:, :2], axis=1)
    assert radial.max() < 0.3 * 1.005


def test_bad_kind_is_refused():
    with pytest.raises(ValueError, match="not a sphere or cylinder"):
        proxy_mesh_data(Shape("box", np.eye(4), (1, 1, 1), MAT, 1, 1, name="b"))
