"""scenes.mesh batched tessellation and scenes.materials bakes: the vectorised paths the merged mesh uses
give, bit for bit, what the straightforward per-shape / full-grid formulas give (the merged mesh's arrays
must not change when it is built faster), and bad shapes are refused with Shape.validate's own error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenes import materials
from scenes.geometry import rotate, transform
from scenes.mesh import (
    box_faces,
    box_mesh_many,
    mesh_data,
    primitive_arrays,
    proxy_corners_many,
    proxy_mesh_data,
    proxy_mesh_many,
)
from scenes.proxy_mesh import _unit_proxy
from scenes.scene import Material, Shape
from scenes.tessellation import box_template
from scenes.transforms import pose, rot_x, rot_y, rot_z

MAT = Material("m", (0.4, 0.3, 0.2), 0.5)


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        R = rot_z(rng.uniform(-np.pi, np.pi)) @ rot_y(rng.uniform(-1, 1)) @ rot_x(rng.uniform(-np.pi, np.pi))
        out.append(pose(tuple(rng.uniform(-40, 40, 3)), R))
    return np.array(out)


def _same_bits(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    assert a.tobytes() == b.tobytes()  # stricter than ==: the sign of zero counts too


def test_box_mesh_many_is_the_per_box_formula_bit_for_bit():
    rng = np.random.default_rng(0)
    poses, sizes, tile = _poses(40, 1), rng.uniform(0.01, 30.0, (40, 3)), rng.uniform(0.05, 3.0, 40)
    pos, nrm, uv = box_mesh_many(poses, sizes, tile)
    sign, n0, axes, _ = box_template()
    for i in range(40):  # the per-shape formula: half extents, inverse-transpose normals, surface coordinates
        half = sizes[i] / 2.0
        p = sign * half
        nmat = np.linalg.inv(poses[i][:3, :3]).T
        wn = rotate(nmat, n0)
        wn /= np.maximum(np.linalg.norm(wn, axis=1, keepdims=True), 1e-30)
        _same_bits(pos[i], transform(poses[i], p))
        _same_bits(nrm[i], wn)
        _same_bits(uv[i], (p[np.arange(24)[:, None], axes] + half[axes]) / tile[i])
    shape = Shape("box", poses[3], tuple(sizes[3]), MAT, 1, 1)
    m = mesh_data(shape, float(tile[3]))
    _same_bits(m.positions, pos[3])
    np.testing.assert_array_equal(m.faces, box_faces())


@pytest.mark.parametrize("kind", ["sphere", "cylinder"])
def test_proxy_batches_are_the_per_shape_formula_bit_for_bit(kind):
    rng = np.random.default_rng(2)
    r = rng.uniform(0.02, 4.0, 25)
    sizes = np.stack([r, r, r if kind == "sphere" else rng.uniform(0.05, 9.0, 25)], axis=1)
    poses = _poses(25, 3)
    pos, nrm, uv = proxy_mesh_many(kind, poses, sizes)
    corners, cn, corner, cuv = proxy_corners_many(kind, poses, sizes)
    assert corners.shape[1] < len(corner)  # the distinct corners are fewer than the unindexed ones
    tri, n0, uv0 = _unit_proxy(kind, 32, 3)
    for i in range(25):  # on every unindexed corner, as one proxy_mesh_data call per shape used to
        scale = sizes[i] if kind == "cylinder" else np.full(3, r[i])
        nmat = np.linalg.inv(poses[i][:3, :3] @ np.diag(scale)).T
        wn = rotate(nmat, n0.reshape(-1, 3))
        wn /= np.maximum(np.linalg.norm(wn, axis=1, keepdims=True), 1e-30)
        _same_bits(pos[i], transform(poses[i], tri.reshape(-1, 3) * scale))
        _same_bits(nrm[i], wn)
        _same_bits(corners[i][corner], pos[i])
        _same_bits(cn[i][corner], nrm[i])
    _same_bits(uv, uv0.reshape(-1, 2))
    _same_bits(cuv, uv)
    m = proxy_mesh_data(Shape(kind, poses[7], tuple(sizes[7]), MAT, 1, 1))
    _same_bits(m.positions, pos[7])
    np.testing.assert_array_equal(m.faces, np.arange(len(m.positions)).reshape(-1, 3))


def _bad(case: str) -> Shape:
    T = pose((1.0, 2.0, 3.0), rot_z(0.3))
    s = Shape("cylinder", T, (0.2, 0.2, 1.0), MAT, 5, 1, name="bad")
    if case == "nan pose":
        s.pose = T.copy()
        s.pose[0, 3] = np.nan
    elif case == "singular pose":
        s.pose = T @ np.diag([1.0, 0.0, 1.0, 1.0])
    elif case == "zero size":
        s.size = (0.2, 0.0, 1.0)
    elif case == "instance 0":
        s.instance_id = 0
    elif case == "texture":
        s.material = Material("m", (0.4, 0.3, 0.2), 0.5, texture={"kind": "image", "path": "x.png"})
    return s


@pytest.mark.parametrize("case", ["nan pose", "singular pose", "zero size", "instance 0", "texture"])
def test_primitive_arrays_refuses_what_validate_refuses_with_its_message(case):
    good = [Shape("box", p, (1.0, 2.0, 3.0), MAT, i + 1, 1, name=f"b{i}") for i, p in enumerate(_poses(6, 4))]
    bad = _bad(case)
    with pytest.raises(ValueError) as expected:
        bad.validate()
    with pytest.raises(ValueError) as got:
        primitive_arrays(good[:3] + [bad] + good[3:])
    assert str(got.value) == str(expected.value)
    assert "'bad'" in str(got.value)


def test_primitive_arrays_gives_the_poses_and_sizes_and_names_a_misshaped_size():
    shapes = [Shape("sphere", p, (0.5, 0.5, 0.5), MAT, i + 1, 1) for i, p in enumerate(_poses(4, 5))]
    poses, sizes = primitive_arrays(shapes)
    np.testing.assert_array_equal(poses, np.array([s.pose for s in shapes]))
    np.testing.assert_array_equal(sizes, np.full((4, 3), 0.5))
    shapes[2].size = (0.5, 0.5)
    shapes[2].name = "short"
    with pytest.raises(ValueError, match="'short'.*3 entries"):
        primitive_arrays(shapes)


def _full_grid_tile(mat: Material, res: int) -> np.ndarray:
    """bake_tile's definition on the full (res, res) meshgrid, one texture_weight call per copy."""
    tex, T = mat.texture, materials.texture_tile_metres(mat)
    c = (np.arange(res) + 0.5) * T / res
    u, v = np.meshgrid(c, c)
    if tex["kind"] != "noise":
        return materials.evaluate_texture(mat, u, v).astype(np.float32)
    w = (materials.texture_weight(tex, u, v) * (T - u) * (T - v) + materials.texture_weight(tex, u - T, v) * u * (T - v)
         + materials.texture_weight(tex, u - T, v - T) * u * v + materials.texture_weight(tex, u, v - T) * (T - u) * v
         ) / (T * T)
    a1, a2 = np.asarray(mat.albedo, np.float64), np.asarray(tex["albedo2"], np.float64)
    return (a1 * (1.0 - w[..., None]) + a2 * w[..., None]).astype(np.float32)


TEXTURES = [{"kind": "checker", "scale": 0.05, "albedo2": [0.1, 0.6, 0.2]},
            {"kind": "stripes", "scale": 0.0031, "albedo2": [0.9, 0.9, 0.85]},
            {"kind": "noise", "scale": 0.742076, "albedo2": [0.07, 0.07, 0.07], "seed": 2040040867},
            {"kind": "noise", "scale": 0.004, "albedo2": [0.3, 0.1, 0.05], "seed": 7}]


@pytest.mark.parametrize("tex", TEXTURES, ids=lambda t: f"{t['kind']}-{t['scale']}")
def test_bakes_on_the_separable_grid_are_the_full_grid_formula_bit_for_bit(tex):
    mat = Material("t", (0.42, 0.25, 0.12), 0.6, texture=tex)
    for res in (64, 17):
        _same_bits(materials.bake_tile(mat, res), _full_grid_tile(mat, res))
        for eu, ev in ((2 * math.pi * 1.7, math.pi * 1.7), (2 * math.pi * 0.01, 3.3), (40.0, 0.2)):
            c = (np.arange(res) + 0.5) / res
            u, v = np.meshgrid(c * eu, c * ev)
            expect = materials.evaluate_texture(mat, u, v).astype(np.float32)
            _same_bits(materials.bake_surface(mat, eu, ev, res), expect)
    plain = Material("p", (0.2, 0.5, 0.7), 0.4)
    flat = np.broadcast_to(np.float32([0.2, 0.5, 0.7]), (8, 8, 3)).copy()
    _same_bits(materials.bake_surface(plain, 1.0, 2.0, 8), flat)
    _same_bits(materials.bake_tile(plain, 8), flat)


@pytest.mark.parametrize("tex", TEXTURES, ids=lambda t: f"{t['kind']}-{t['scale']}")
def test_bake_surfaces_bakes_each_surface_as_its_own_bake_surface(tex):
    mat = Material("t", (0.42, 0.25, 0.12), 0.6, texture=tex)
    extents = [(2 * math.pi * r, math.pi * r) for r in (0.05, 0.7, 2.9)] + [(2 * math.pi * 0.2, 4.0), (40.0, 0.3)]
    got = materials.bake_surfaces(mat, [e[0] for e in extents], [e[1] for e in extents], 32)
    c = (np.arange(32) + 0.5) / 32
    for k, (eu, ev) in enumerate(extents):
        u, v = np.meshgrid(c * eu, c * ev)
        _same_bits(got[k], materials.evaluate_texture(mat, u, v).astype(np.float32))
        _same_bits(got[k], materials.bake_surface(mat, eu, ev, 32))
    dense = materials.bake_surfaces(mat, [e[0] for e in extents[:4]], [e[1] for e in extents[:4]], 32)
    _same_bits(dense, got[:4])  # without the (40 m, feature-size 4 mm) surface every grid takes the dense path


def test_bake_tiles_bakes_each_material_as_its_own_bake_tile():
    mats = [Material(f"t{i}", (0.1 + 0.1 * i, 0.3, 0.2), 0.5, texture=t) for i, t in enumerate(TEXTURES * 2)]
    mats[5] = Material("t5", (0.7, 0.3, 0.2), 0.5, texture={**TEXTURES[2], "seed": 123456789, "scale": 0.31})
    got = materials.bake_tiles(mats, 24)
    for k, m in enumerate(mats):
        _same_bits(got[k], _full_grid_tile(m, 24))
