"""No two instances share a coplanar, same-facing, overlapping face: where two objects' faces lie in one
plane over an area, which instance a pixel shows is decided by float rounding (and by triangle order in
the renderer's acceleration structure), so instance, semantic and NIR maps would be ambiguous there.

Checked for the pallet parts of the warehouse scenes (deck boards were wider than their spacing) and
for the sofa parts of indoor_room (base, back and arms shared their outer faces).
`coplanar_overlaps` still reports other pairs in generated scenes (indoor walls, shelves against
walls, books; street building entrances on the sidewalk; rare interpenetrating packages), which are
not fixed yet. Faces that touch back to back (opposite normals, e.g. a box standing on the floor) are
fine: neither is visible there."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from scenes.geometry import transform
from scenes.mesh import box_local, rectangle_local

PLANE_TOL = 1e-6  # metres: faces closer than this to one plane count as coplanar
AREA_EPS = 1e-4  # metres: overlaps thinner than this (shared edges) are not overlaps


def _faces(scene):
    """(instance, name, unit normal, world corners (4, 3)) of every box face and of every rectangle's
    visible side (the one facing camera 0, as the renderer orients it)."""
    eye = np.asarray(scene.cameras[0].T_world_cam)[:3, 3]
    out = []
    for s in scene.shapes:
        if s.kind not in ("box", "rectangle"):
            continue
        T = np.asarray(s.pose, np.float64)
        pos, nrm, _, _ = box_local(s.size) if s.kind == "box" else rectangle_local(s.size)
        nmat = np.linalg.inv(T[:3, :3]).T
        for k in range(len(pos) // 4):
            w = transform(T, pos[4 * k:4 * k + 4])
            n = nmat @ nrm[4 * k]
            n /= np.linalg.norm(n)
            if s.kind == "rectangle" and n @ (eye - w.mean(0)) < 0:
                n = -n
            out.append((s.instance_id, s.name, n, w))
    return out


def _overlap(a: np.ndarray, b: np.ndarray, n: np.ndarray) -> bool:
    """Positive-area overlap of two convex planar quads: no separating axis among their edge normals."""
    u = (a[1] - a[0]) / np.linalg.norm(a[1] - a[0])
    v = np.cross(n, u)
    A, B = np.stack([a @ u, a @ v], 1), np.stack([b @ u, b @ v], 1)
    for P in (A, B):
        for i in range(len(P)):
            e = P[(i + 1) % len(P)] - P[i]
            ax = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            pa, pb = A @ ax, B @ ax
            if min(pa.max(), pb.max()) - max(pa.min(), pb.min()) <= AREA_EPS:
                return False
    return True


def coplanar_overlaps(scene) -> list[tuple[str, str]]:
    """Name pairs of different instances with a coplanar, same-facing, overlapping face."""
    fs = _faces(scene)
    groups: dict = {}
    for i, (_, _, n, _) in enumerate(fs):
        groups.setdefault(tuple(np.round(n, 4)), []).append(i)
    bad = []
    for idx in groups.values():
        d = np.array([fs[i][2] @ fs[i][3][0] for i in idx])
        order = np.argsort(d)
        for a in range(len(order)):
            for b in range(a + 1, len(order)):
                i, j = idx[order[a]], idx[order[b]]
                if d[order[b]] - d[order[a]] > PLANE_TOL:
                    break
                if fs[i][0] != fs[j][0] and abs(fs[i][2] @ fs[j][2]) > 1 - 1e-9 and _overlap(fs[i][3], fs[j][3],
                                                                                                fs[i][2]):
                    bad.append((fs[i][1], fs[j][1]))
    return bad


def test_detector_finds_a_coplanar_overlap():
    s = scenes.generate("warehouse_black", 0, width=32, height=24)
    twin = s.shapes[-1]
    from dataclasses import replace

    s.shapes.append(replace(twin, instance_id=max(x.instance_id for x in s.shapes) + 1, name="twin"))
    assert ("twin" in {n for pair in coplanar_overlaps(s) for n in pair}) == (twin.kind in ("box", "rectangle"))


PALLET = ("deck_board", "bottom_board", "block")


@pytest.mark.parametrize("name", ["warehouse_black", "warehouse"])
def test_pallet_parts_have_no_coplanar_overlaps(name):
    seen = 0
    for seed in range(16):
        s = scenes.generate(name, seed, width=32, height=24)
        seen += sum(x.name == "deck_board" for x in s.shapes)
        bad = [p for p in coplanar_overlaps(s) if p[0] in PALLET and p[1] in PALLET]
        assert not bad, f"{name} seed {seed}: {bad[:5]}"
    assert seen >= 5


def test_sofa_parts_have_no_coplanar_overlaps():
    seen = 0
    for seed in range(12):
        s = scenes.generate("indoor_room", seed, width=32, height=24)
        seen += sum(x.name == "sofa_base" for x in s.shapes)
        bad = [p for p in coplanar_overlaps(s) if p[0].startswith("sofa_") and p[1].startswith("sofa_")]
        assert not bad, f"seed {seed}: {bad}"
    assert seen >= 3
