"""Furniture of the indoor room, each piece built from primitives at a free spot of the floor plan.

A `Floorplan` holds the axis-aligned footprints already taken (and a keep-out disc around the
camera); every piece is placed by rejection sampling against it, so pieces never overlap and the
camera never starts inside one. Pieces: tables with chairs and table items, shelves against walls
with items (books, jars, balls, boxes), sofas against walls, floor lamps, and the user's asset
furniture (`scenes.assets`). Units are metres, +z up; a piece turns by quarter turns about z.
"""

from __future__ import annotations

import numpy as np

from scenes.builder import SceneBuilder
from scenes.materials import sample_material
from scenes.transforms import pose, rot_z

ITEM_KINDS = ("book", "jar", "ball", "box")


def asset_piece(b: SceneBuilder, rng, plan: Floorplan, lib) -> None:
    """One of the user's furniture meshes standing on the floor at a free spot, a random quarter turn."""
    asset = lib.choose(rng)
    lx, ly, _ = asset.extent
    q = int(rng.integers(4))
    for _ in range(20):
        x, y = rng.uniform(0.0, plan.W), rng.uniform(0.0, plan.D)
        r = _footprint(x, y, lx, ly, q)
        if plan.free(r):
            plan.take(r)
            b.mesh(pose((x, y, 0.0), _R(q)), asset.vertices, asset.faces, asset.draw_material(rng), asset.semantic,
                   name=asset.name, uv=asset.uv)
            return


def _up_to(rng, lo: float, hi: float) -> float:
    """Uniform in [min(lo, hi), hi]: `lo` is the preferred minimum, `hi` the room available (one draw)."""
    return float(rng.uniform(min(lo, hi), hi))


class Floorplan:
    """Axis-aligned footprints (x0, y0, x1, y1) already taken, for rejection sampling."""

    def __init__(self, W: float, D: float, keepout: tuple[float, float, float], items: int):
        self.W, self.D = W, D
        self.items_left = int(items)  # small objects still allowed (the pool bound)
        self.rects: list[tuple[float, float, float, float]] = []
        self.keepout = keepout  # (cx, cy, radius) around the camera

    def free(self, r) -> bool:
        x0, y0, x1, y1 = r
        if x0 < 0.02 or y0 < 0.02 or x1 > self.W - 0.02 or y1 > self.D - 0.02:
            return False
        cx, cy, rad = self.keepout
        dx = max(x0 - cx, 0.0, cx - x1)
        dy = max(y0 - cy, 0.0, cy - y1)
        if dx * dx + dy * dy < rad * rad:
            return False
        return all(x1 <= a0 or x0 >= a1 or y1 <= b0 or y0 >= b1 for a0, b0, a1, b1 in self.rects)

    def take(self, r) -> None:
        self.rects.append(r)


def _footprint(cx, cy, lx, ly, quarter_turns: int, margin: float = 0.0):
    if quarter_turns % 2:
        lx, ly = ly, lx
    return (cx - lx / 2 - margin, cy - ly / 2 - margin, cx + lx / 2 + margin, cy + ly / 2 + margin)


def _against_wall(plan: Floorplan, lx: float, ly: float, rng, tries: int = 20):
    """Centre and yaw (back toward the wall: local -y faces the wall) of an lx x ly piece against a
    random wall; None if it does not fit."""
    for _ in range(tries):
        wall = int(rng.integers(4))
        if lx > (plan.W if wall % 2 == 0 else plan.D) - 0.1:
            continue  # does not fit along this wall
        if wall == 0:  # y = 0 wall, piece faces +y
            cx, cy, q = rng.uniform(lx / 2, plan.W - lx / 2), ly / 2 + 0.03, 0
        elif wall == 1:  # x = W wall, faces -x
            cx, cy, q = plan.W - ly / 2 - 0.03, rng.uniform(lx / 2, plan.D - lx / 2), 1
        elif wall == 2:  # y = D wall, faces -y
            cx, cy, q = rng.uniform(lx / 2, plan.W - lx / 2), plan.D - ly / 2 - 0.03, 2
        else:  # x = 0 wall, faces +x
            cx, cy, q = ly / 2 + 0.03, rng.uniform(lx / 2, plan.D - lx / 2), 3
        r = _footprint(cx, cy, lx, ly, q)
        if plan.free(r):
            plan.take(r)
            return cx, cy, q
    return None


def _R(q: int) -> np.ndarray:
    return rot_z(q * np.pi / 2)


def _local(cx, cy, q, x, y, z):
    """World point of a piece-local offset (x, y, z) for a piece at (cx, cy) turned q quarter turns."""
    p = _R(q) @ np.array([x, y, z])
    return (cx + p[0], cy + p[1], p[2])


def _item(b: SceneBuilder, rng, plan: Floorplan, x, y, z, space: tuple[float, float, float], q: int,
          parent: int) -> None:
    """One small object standing at (x, y, z) (its bottom), fitting in `space` (lx, ly, lz)."""
    if plan.items_left <= 0:
        return
    plan.items_left -= 1
    kind = ITEM_KINDS[int(rng.integers(len(ITEM_KINDS)))]
    lx, ly, lz = (max(v, 0.02) for v in space)
    if kind == "book":
        h = _up_to(rng, 0.15, min(0.3, lz))
        t = rng.uniform(0.02, 0.05)
        b.box((x, y, z + h / 2), (t, min(ly, rng.uniform(0.12, 0.22)), h), sample_material("book_paper", rng),
              "small_object", R=_R(q), name="book", parent=parent)
    elif kind == "jar":
        r = _up_to(rng, 0.03, min(0.07, lx / 2, ly / 2))
        h = _up_to(rng, 0.06, min(0.25, lz))
        mat = sample_material("ceramic" if rng.random() < 0.5 else "plastic", rng)
        b.cylinder((x, y, z + h / 2), r, h, mat, "small_object", name="jar", parent=parent)
    elif kind == "ball":
        r = _up_to(rng, 0.03, min(0.1, lx / 2, ly / 2, lz / 2))
        b.sphere((x, y, z + r), r, sample_material("plastic", rng), "small_object", name="ball", parent=parent)
    else:
        sx, sy = _up_to(rng, 0.06, min(0.3, lx)), _up_to(rng, 0.06, min(0.25, ly))
        h = _up_to(rng, 0.04, min(0.25, lz))
        mat = sample_material("brown_cardboard" if rng.random() < 0.5 else "white_laminate", rng)
        b.box((x, y, z + h / 2), (sx, sy, h), mat, "small_object", R=_R(q), name="storage_box", parent=parent)


def table(b, cfg, rng, plan) -> None:
    f = cfg["furniture"]
    L, Wd = rng.uniform(0.8, 1.6), rng.uniform(0.6, 0.9)
    h = rng.uniform(0.71, 0.77)
    n_chairs = int(rng.integers(f["chairs_per_table"][0], f["chairs_per_table"][1] + 1))
    q = int(rng.integers(2))
    for _ in range(20):
        cx, cy = rng.uniform(0.3, plan.W - 0.3), rng.uniform(0.3, plan.D - 0.3)
        r = _footprint(cx, cy, L, Wd, q, margin=0.55 if n_chairs else 0.0)
        if plan.free(r):
            plan.take(r)
            break
    else:
        return
    wood = sample_material("furniture_wood" if rng.random() < 0.7 else "white_laminate", rng)
    top_t = rng.uniform(0.03, 0.05)
    top = b.box((cx, cy, h - top_t / 2), (L, Wd, top_t), wood, "table", R=_R(q), name="table_top")
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.cylinder(_local(cx, cy, q, sx * (L / 2 - 0.06), sy * (Wd / 2 - 0.06), (h - top_t) / 2), 0.025,
                       h - top_t, wood, "table", name="table_leg", parent=top)
    for _ in range(int(rng.integers(f["table_items"][0], f["table_items"][1] + 1))):
        _item(b, rng, plan, *_local(cx, cy, q, rng.uniform(-L / 2 + 0.1, L / 2 - 0.1), rng.uniform(-Wd / 2 + 0.1,
              Wd / 2 - 0.1), h)[:2], h, (0.2, 0.2, 0.3), q, top)
    # chairs around: long sides first, facing the table
    seats = [(0, -1), (0, 1), (-1, 0), (1, 0)]
    chair_mat = sample_material("furniture_wood" if rng.random() < 0.6 else "plastic", rng)
    for k in range(n_chairs):
        side = seats[k % 4]
        off = (k // 4) * 0.5 - 0.25 if n_chairs > 4 and side[0] == 0 else 0.0
        lx = side[0] * (L / 2 + 0.3) + (off if side[0] == 0 else 0.0)
        ly = side[1] * (Wd / 2 + 0.3)
        x, y, _ = _local(cx, cy, q, lx, ly, 0.0)
        face = np.arctan2(cy - y, cx - x)  # chair front (+x local) toward the table centre
        _chair(b, rng, x, y, face + rng.normal(0, 0.1), chair_mat)


def _chair(b, rng, x, y, yaw, mat) -> None:
    s = rng.uniform(0.4, 0.48)
    seat_h = rng.uniform(0.43, 0.48)
    R = rot_z(yaw)
    seat = b.box((x, y, seat_h - 0.02), (s, s, 0.04), mat, "chair", R=R, name="chair_seat")
    for sx in (-1, 1):
        for sy in (-1, 1):
            p = R @ np.array([sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), 0.0])
            b.cylinder((x + p[0], y + p[1], (seat_h - 0.04) / 2), 0.018, seat_h - 0.04, mat, "chair",
                       name="chair_leg", parent=seat)
    bh = rng.uniform(0.35, 0.5)
    p = R @ np.array([-s / 2 + 0.015, 0.0, 0.0])
    b.box((x + p[0], y + p[1], seat_h + bh / 2), (0.03, s, bh), mat, "chair", R=R, name="chair_back", parent=seat)


def shelf(b, cfg, rng, plan) -> None:
    f = cfg["furniture"]
    L, Dp = rng.uniform(0.6, 1.6), rng.uniform(0.28, 0.42)
    H = rng.uniform(1.0, min(2.2, cfg["room"]["height"][0] - 0.2))
    spot = _against_wall(plan, L, Dp, rng)
    if spot is None:
        return
    cx, cy, q = spot
    mat = sample_material("furniture_wood" if rng.random() < 0.5 else "white_laminate", rng)
    t = 0.02
    side = b.box(_local(cx, cy, q, -L / 2 + t / 2, 0, H / 2), (t, Dp, H), mat, "shelf", R=_R(q), name="shelf_side")
    b.box(_local(cx, cy, q, L / 2 - t / 2, 0, H / 2), (t, Dp, H), mat, "shelf", R=_R(q), name="shelf_side", parent=side)
    b.box(_local(cx, cy, q, 0, -Dp / 2 + 0.005, H / 2), (L - 2 * t, 0.01, H), mat, "shelf", R=_R(q),
          name="shelf_back", parent=side)
    levels = int(rng.integers(f["shelf_levels"][0], f["shelf_levels"][1] + 1))
    zs = np.linspace(0.05, H - t / 2, levels + 1)
    gap = zs[1] - zs[0]
    for li, z in enumerate(zs):
        b.box(_local(cx, cy, q, 0, 0, z), (L - 2 * t, Dp - 0.01, t), mat, "shelf", R=_R(q), name="shelf_board",
              parent=side)
        if li == levels:
            break
        n = int(rng.integers(f["items_per_level"][0], f["items_per_level"][1] + 1))
        xs = np.sort(rng.uniform(-L / 2 + 0.1, L / 2 - 0.1, n))
        for x in xs:
            px, py, _ = _local(cx, cy, q, x, rng.uniform(-0.05, 0.05), 0.0)
            _item(b, rng, plan, px, py, z + t / 2, (0.14, Dp - 0.06, gap - t - 0.02), q, side)


def sofa(b, cfg, rng, plan) -> None:
    L, Dp = rng.uniform(1.5, 2.3), rng.uniform(0.8, 1.0)
    spot = _against_wall(plan, L, Dp, rng)
    if spot is None:
        return
    cx, cy, q = spot
    fab = sample_material("fabric", rng)
    seat_h = rng.uniform(0.38, 0.45)
    arm_w = rng.uniform(0.12, 0.22)
    back_t = rng.uniform(0.15, 0.25)
    back_h = rng.uniform(0.75, 0.9)
    arm_h = rng.uniform(0.55, 0.65)
    # base between the arms and in front of the back, arms in front of the back: parts touch but no two
    # share a face plane over an area (that would make the visible instance id ambiguous)
    base = b.box(_local(cx, cy, q, 0, back_t / 2, (seat_h - 0.12) / 2), (L - 2 * arm_w, Dp - back_t, seat_h - 0.12),
                 fab, "sofa", R=_R(q), name="sofa_base")
    b.box(_local(cx, cy, q, 0, -Dp / 2 + back_t / 2, back_h / 2), (L, back_t, back_h), fab, "sofa", R=_R(q),
          name="sofa_back", parent=base)
    for s in (-1, 1):
        b.box(_local(cx, cy, q, s * (L / 2 - arm_w / 2), back_t / 2, arm_h / 2), (arm_w, Dp - back_t, arm_h), fab,
              "sofa", R=_R(q), name="sofa_arm", parent=base)
    n = int(rng.integers(2, 4))
    inner = L - 2 * arm_w
    cw = inner / n
    for k in range(n):
        x = -inner / 2 + cw * (k + 0.5)
        b.box(_local(cx, cy, q, x, back_t / 2, seat_h - 0.06), (cw - 0.01, Dp - back_t - 0.02, 0.12), fab, "sofa",
              R=_R(q), name="sofa_cushion", parent=base)


SHADE_HEIGHT = 0.28  # metres: a floor lamp's shade (a closed cylinder)


def floor_lamp(b, cfg, rng, plan) -> tuple[float, float, float, float] | None:
    """A floor lamp (base, pole, shade) on a free spot; returns (x, y, z of the shade's bottom face,
    shade radius), where `scenes.indoor` hangs its light, or None when no spot was free."""
    for _ in range(20):
        x, y = rng.uniform(0.3, plan.W - 0.3), rng.uniform(0.3, plan.D - 0.3)
        r = (x - 0.2, y - 0.2, x + 0.2, y + 0.2)
        if plan.free(r):
            plan.take(r)
            break
    else:
        return None
    metal = sample_material("pole_metal", rng)
    h = rng.uniform(1.4, 1.7)
    base = b.cylinder((x, y, 0.015), rng.uniform(0.12, 0.17), 0.03, metal, "lamp", name="lamp_base")
    b.cylinder((x, y, 0.03 + h / 2), 0.012, h, metal, "lamp", name="lamp_pole", parent=base)
    r_shade = rng.uniform(0.15, 0.22)
    b.cylinder((x, y, h + 0.1), r_shade, SHADE_HEIGHT, sample_material("lamp_shade", rng), "lamp",
               name="lamp_shade", parent=base)
    return x, y, h + 0.1 - SHADE_HEIGHT / 2, r_shade
