"""Indoor room: walls, floor, ceiling, a window and furniture built from primitives.

The room spans [0, W] x [0, D] x [0, H] (inner faces; walls, floor and ceiling are 0.1 m thick
boxes outside it). A window is an opening in one wall (the wall is built from four boxes around
it, plus a frame); a bright area emitter 0.3 m outside the opening, facing in, stands in for the
sky. Ceiling lamps are area emitters 1 mm below a thin white fixture box (so a G-buffer that stops
at the emitter and one that ignores it differ by 1 mm). A dim constant term is the ambient bounce.

Furniture (all boxes / cylinders / spheres): tables with chairs around them, shelves against walls
with items (books, jars, balls, boxes), a sofa against a wall, floor lamps, a rug, pictures on
walls, a door; with `assets.folders` set, also `assets.count` of the user's furniture meshes
(`scenes.assets`) on the floor. Footprints are placed by rejection sampling against each other and a keep-out
disc around the camera, so the camera never starts inside furniture.

Camera: NYU-Depth-v2 Kinect intrinsics at 640 x 480 (fx 518.86, fy 519.47, cx 325.58, cy 253.74,
the values commonly used with the NYUv2 toolbox), 1.0-1.8 m above the floor, looking into the
room with a small downward pitch.
"""

from __future__ import annotations

import numpy as np

from scenes import assets
from scenes import config as C
from scenes.builder import SceneBuilder
from scenes.cameras import jittered_intrinsics
from scenes.materials import sample_material
from scenes.scene import Scene
from scenes.transforms import camera_forward, pose, rot_x, rot_z

WALL_T = 0.1
# boxes of the shell: floor, ceiling, 4 walls of which one may be split into 4 around the window,
# window frame (4), door (1), ceiling-lamp fixtures (counted from lights.ceiling_lamps)
SHELL_BOXES = 2 + 3 + 4 + 4 + 1
TABLE_BOXES, TABLE_CYL = 1, 4
CHAIR_BOXES, CHAIR_CYL = 2, 4
SHELF_BOXES_BASE = 3  # two sides + back; plus one board per level
SOFA_BOXES = 4 + 3  # base, back, 2 arms, up to 3 cushions
LAMP_CYL = 3
ITEM_KINDS = ("book", "jar", "ball", "box")


def validate(cfg: dict, scene: str) -> None:
    C.check_camera(cfg, scene, height=(0.2, 3.0))
    C.check_range(cfg, "camera.pitch_deg", -60.0, 80.0, scene)
    C.check_value(cfg, "camera.roll_deg", 0.0, 45.0, scene)
    C.check_value(cfg, "camera.yaw_jitter_deg", 0.0, 180.0, scene)
    C.check_range(cfg, "room.width", 2.0, 30.0, scene)
    C.check_range(cfg, "room.depth", 2.0, 30.0, scene)
    hlo, _ = C.check_range(cfg, "room.height", 2.0, 10.0, scene)
    if cfg["camera"]["height"][1] > hlo - 0.2:
        raise C.SceneConfigError(f"{scene}: config key 'camera.height' must stay 0.2 m below 'room.height'[0]")
    C.check_value(cfg, "room.window_probability", 0.0, 1.0, scene)
    C.check_range(cfg, "room.window_width", 0.3, 2.0, scene)
    C.check_range(cfg, "room.window_height", 0.3, 1.6, scene)
    f = cfg["furniture"]
    for key in ("tables", "chairs_per_table", "shelves", "shelf_levels", "items_per_level", "sofas", "floor_lamps",
                "pictures", "table_items"):
        C.check_range(cfg, f"furniture.{key}", 0, 50, scene)
    if f["shelf_levels"][0] < 1:
        raise C.SceneConfigError(f"{scene}: config key 'furniture.shelf_levels' needs at least 1 level")
    C.check_value(cfg, "furniture.rug_probability", 0.0, 1.0, scene)
    C.check_value(cfg, "furniture.max_items", 0, 10_000, scene)
    C.check_range(cfg, "lights.ceiling_lamps", 0, 8, scene)
    C.check_range(cfg, "lights.lamp_radiance", 0.0, 1e4, scene)
    C.check_range(cfg, "lights.window_radiance", 0.0, 1e4, scene)
    C.check_range(cfg, "lights.floor_lamp_intensity", 0.0, 1e4, scene)
    C.check_range(cfg, "lights.ambient", 0.0, 100.0, scene)
    if "assets" in cfg:
        C.check_range(cfg, "assets.count", 0, 50, scene)
        assets.library(cfg, scene, "furniture")  # loads and checks every asset (errors name the file)


def max_shapes(cfg: dict) -> dict[str, int]:
    """Pool bound per shape kind for this config (any seed)."""
    f = cfg["furniture"]
    t, c, sh = f["tables"][1], f["chairs_per_table"][1], f["shelves"][1]
    lv, it, so = f["shelf_levels"][1], f["items_per_level"][1], f["sofas"][1]
    lamps, pics, ti = f["floor_lamps"][1], f["pictures"][1], f["table_items"][1]
    items = min(sh * lv * it + t * ti, f["max_items"])  # each item is one box, cylinder or sphere
    boxes = (SHELL_BOXES + cfg["lights"]["ceiling_lamps"][1] + t * TABLE_BOXES + t * c * CHAIR_BOXES
             + sh * (SHELF_BOXES_BASE + lv + 1) + so * SOFA_BOXES + 1 + pics + items)
    cylinders = t * TABLE_CYL + t * c * CHAIR_CYL + lamps * LAMP_CYL + items
    lib = assets.library(cfg, "indoor_room", "furniture")
    n_assets = int(cfg["assets"]["count"][1]) if lib else 0
    return {"box": boxes, "cylinder": cylinders, "sphere": items, "rectangle": 0, "mesh": n_assets,
            "mesh_vertices": lib.max_vertices if lib else 0, "mesh_faces": lib.max_faces if lib else 0}


def _asset_piece(b: SceneBuilder, rng, plan: _Floorplan, lib) -> None:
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


class _Floorplan:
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


def _against_wall(plan: _Floorplan, lx: float, ly: float, rng, tries: int = 20):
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


def _item(b: SceneBuilder, rng, plan: _Floorplan, x, y, z, space: tuple[float, float, float], q: int,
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


def _table(b, cfg, rng, plan) -> None:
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


def _shelf(b, cfg, rng, plan) -> None:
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


def _sofa(b, cfg, rng, plan) -> None:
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


def _floor_lamp(b, cfg, rng, plan) -> tuple[float, float, float] | None:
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
    b.cylinder((x, y, h + 0.1), rng.uniform(0.15, 0.22), 0.28, sample_material("lamp_shade", rng), "lamp",
               name="lamp_shade", parent=base)
    return x, y, h + 0.1


def _shell(b, cfg, rng, W, D, H):
    """Floor, ceiling, walls (one possibly with a window opening), door; returns the window
    (wall index, centre along the wall, sill z, width, height) or None."""
    room = cfg["room"]
    floor_mat = sample_material(("wood_floor", "floor_tile", "concrete")[int(rng.choice(3, p=[0.55, 0.35, 0.1]))],
                                rng)
    b.box((W / 2, D / 2, -WALL_T / 2), (W + 2 * WALL_T, D + 2 * WALL_T, WALL_T), floor_mat, "floor", name="floor")
    b.box((W / 2, D / 2, H + WALL_T / 2), (W + 2 * WALL_T, D + 2 * WALL_T, WALL_T), sample_material("ceiling_paint",
          rng), "ceiling", name="ceiling")
    wall_mat = sample_material("painted_wall", rng)
    window = None
    win_wall = int(rng.integers(4)) if rng.random() < room["window_probability"] else -1
    # wall k: 0 at y = 0 (runs along x), 1 at x = W, 2 at y = D, 3 at x = 0
    for k in range(4):
        along = W if k % 2 == 0 else D
        if k == win_wall:
            ww = min(rng.uniform(*room["window_width"]), along - 0.6)
            wh = min(rng.uniform(*room["window_height"]), H - 1.0)
            sill = rng.uniform(0.7, max(0.71, H - wh - 0.25))
            c = rng.uniform(ww / 2 + 0.3, along - ww / 2 - 0.3)
            pieces = [  # (u0, u1, z0, z1) in wall coordinates
                (0.0, c - ww / 2, 0.0, H), (c + ww / 2, along, 0.0, H),
                (c - ww / 2, c + ww / 2, 0.0, sill), (c - ww / 2, c + ww / 2, sill + wh, H)]
            window = (k, c, sill, ww, wh)
        else:
            pieces = [(0.0, along, 0.0, H)]
        first = 0
        for u0, u1, z0, z1 in pieces:
            if u1 - u0 < 1e-3 or z1 - z0 < 1e-3:
                continue
            iid = _wall_box(b, k, W, D, (u0 + u1) / 2, (z0 + z1) / 2, u1 - u0, z1 - z0, WALL_T, -WALL_T / 2,
                            wall_mat, "wall", "wall", first)
            first = first or iid
    if window is not None:
        k, c, sill, ww, wh = window
        frame = sample_material("white_laminate", rng)
        fw = 0.05
        parent = 0
        for du, dz, lu, lz in ((0, -wh / 2 + fw / 2, ww, fw), (0, wh / 2 - fw / 2, ww, fw),
                               (-ww / 2 + fw / 2, 0, fw, wh - 2 * fw), (ww / 2 - fw / 2, 0, fw, wh - 2 * fw)):
            iid = _wall_box(b, k, W, D, c + du, sill + wh / 2 + dz, lu, lz, WALL_T, -WALL_T / 2, frame, "window",
                            "window_frame", parent)
            parent = parent or iid
    door_wall = int(rng.integers(4))
    along = W if door_wall % 2 == 0 else D
    if window is None or door_wall != window[0] or along > 2.5:
        dw = 0.9
        for _ in range(10):
            du = rng.uniform(dw / 2 + 0.1, along - dw / 2 - 0.1)
            if window is None or door_wall != window[0] or abs(du - window[1]) > (window[3] + dw) / 2 + 0.1:
                _wall_box(b, door_wall, W, D, du, 1.03, dw, 2.06, 0.04, 0.02, sample_material("furniture_wood", rng),
                          "door", "door", 0)
                break
    return window


def _wall_box(b, k, W, D, u, z, lu, lz, thick, offset, mat, sem, name, parent) -> int:
    """Box on wall k at position u along it, height z; `offset` is its centre's distance in front of
    the wall's inner face (negative = inside the wall)."""
    if k == 0:
        return b.box((u, -offset, z), (lu, thick, lz), mat, sem, name=name, parent=parent)
    if k == 1:
        return b.box((W + offset, u, z), (thick, lu, lz), mat, sem, name=name, parent=parent)
    if k == 2:
        return b.box((u, D + offset, z), (lu, thick, lz), mat, sem, name=name, parent=parent)
    return b.box((-offset, u, z), (thick, lu, lz), mat, sem, name=name, parent=parent)


def _camera(b: SceneBuilder, cfg: dict, rng, W: float, D: float):
    """The RGB camera somewhere in the room looking roughly at its centre; returns (x, y) (placed
    first, so furniture keeps clear of it)."""
    cam = cfg["camera"]
    cx, cy = rng.uniform(0.5, W - 0.5), rng.uniform(0.5, D - 0.5)
    ch = rng.uniform(*cam["height"])
    to_centre = np.arctan2(D / 2 - cy, W / 2 - cx)
    yaw = to_centre + np.deg2rad(rng.uniform(-cam["yaw_jitter_deg"], cam["yaw_jitter_deg"]))
    pitch = np.deg2rad(rng.uniform(*cam["pitch_deg"]))
    roll = np.deg2rad(rng.uniform(-cam["roll_deg"], cam["roll_deg"]))
    T_cam = camera_forward((cx, cy, ch), yaw, pitch, roll)
    K = jittered_intrinsics(cam["intrinsics"], cfg["width"], cfg["height"], rng, cam["focal_jitter"],
                            cam["principal_jitter_px"])
    b.camera("rgb", K, T_cam, cfg["width"], cfg["height"], cam["near"], cam["far"])
    return cx, cy


def _furniture(b: SceneBuilder, cfg: dict, rng, plan: _Floorplan, name: str) -> list:
    """Sofas, shelves, tables (with chairs and items), the user's asset furniture, floor lamps;
    returns the floor lamps' light positions."""
    fur = cfg["furniture"]
    for _ in range(int(rng.integers(fur["sofas"][0], fur["sofas"][1] + 1))):
        _sofa(b, cfg, rng, plan)
    for _ in range(int(rng.integers(fur["shelves"][0], fur["shelves"][1] + 1))):
        _shelf(b, cfg, rng, plan)
    for _ in range(int(rng.integers(fur["tables"][0], fur["tables"][1] + 1))):
        _table(b, cfg, rng, plan)
    lib = assets.library(cfg, name, "furniture")  # the user's furniture (drawn only when folders are given)
    if lib is not None:
        for _ in range(int(rng.integers(cfg["assets"]["count"][0], cfg["assets"]["count"][1] + 1))):
            _asset_piece(b, rng, plan, lib)
    lamp_lights = []
    for _ in range(int(rng.integers(fur["floor_lamps"][0], fur["floor_lamps"][1] + 1))):
        spot = _floor_lamp(b, cfg, rng, plan)
        if spot is not None:
            lamp_lights.append(spot)
    return lamp_lights


def _decor(b: SceneBuilder, cfg: dict, rng, W: float, D: float, H: float, window) -> None:
    """A rug (sometimes) and pictures on the walls, never over the window."""
    fur = cfg["furniture"]
    if rng.random() < fur["rug_probability"]:
        rx, ry = rng.uniform(1.2, min(3.0, W - 0.4)), rng.uniform(0.8, min(2.2, D - 0.4))
        b.box((rng.uniform(rx / 2 + 0.1, W - rx / 2 - 0.1), rng.uniform(ry / 2 + 0.1, D - ry / 2 - 0.1), 0.005),
              (rx, ry, 0.01), sample_material("fabric", rng), "decor", name="rug")
    for _ in range(int(rng.integers(fur["pictures"][0], fur["pictures"][1] + 1))):
        k = int(rng.integers(4))
        along = W if k % 2 == 0 else D
        pw, ph = rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.8)
        if along < pw + 0.4:
            continue
        u = rng.uniform(pw / 2 + 0.2, along - pw / 2 - 0.2)
        z = rng.uniform(1.3, max(1.31, H - ph / 2 - 0.2))
        if window is not None and k == window[0] and abs(u - window[1]) < (window[3] + pw) / 2 + 0.05:
            continue  # would cover the window
        _wall_box(b, k, W, D, u, z, pw, ph, 0.03, 0.015, sample_material("picture", rng), "decor", "picture", 0)


def _lights(b: SceneBuilder, cfg: dict, rng, W: float, D: float, H: float, window, lamp_lights: list) -> None:
    """Ceiling panels (emitter 1 mm below a white fixture), the window's sky, floor lamps, ambient."""
    li = cfg["lights"]
    fixture = sample_material("white_laminate", rng)
    down = np.diag([1.0, -1.0, -1.0])
    for _ in range(int(rng.integers(li["ceiling_lamps"][0], li["ceiling_lamps"][1] + 1))):
        s = rng.uniform(0.3, 0.6)
        x, y = rng.uniform(s, W - s), rng.uniform(s, D - s)
        b.box((x, y, H - 0.02), (s + 0.04, s + 0.04, 0.04), fixture, "lamp", name="ceiling_lamp")
        L = rng.uniform(*li["lamp_radiance"])
        warm = rng.uniform(0.85, 1.0)  # 2700-4000 K: redder than neutral
        b.light("area", pose((x, y, H - 0.041), down), (L, L * (0.85 + 0.15 * warm), L * warm * 0.8), (s, s))
    if window is not None:
        k, c, sill, ww, wh = window
        L = rng.uniform(*li["window_radiance"])
        sky = (0.8 * L, 0.9 * L, L)  # bluish daylight
        zc = sill + wh / 2
        out = 0.3 + WALL_T
        # rectangle normal (+z local) must point into the room
        if k == 0:
            T = pose((c, -out, zc), rot_x(-np.pi / 2))
        elif k == 1:
            T = pose((W + out, c, zc), np.array([[0, 0, -1.0], [-1.0, 0, 0], [0, 1.0, 0]]))
        elif k == 2:
            T = pose((c, D + out, zc), rot_x(np.pi / 2))
        else:
            T = pose((-out, c, zc), np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]]))
        b.light("area", T, sky, (ww + 0.6, wh + 0.6))
    for x, y, z in lamp_lights:
        inten = rng.uniform(*li["floor_lamp_intensity"])
        b.light("point", pose((x, y, z)), (inten, inten * 0.85, inten * 0.65))
    amb = rng.uniform(*li["ambient"])
    b.light("constant", np.eye(4), (amb, amb, amb))


def generate(name: str, seed: int, cfg: dict) -> Scene:
    """One furnished room. The steps run in this order, each drawing from one generator seeded by
    `seed` (the order is part of the output: a new step goes at the end): room size, shell (walls,
    floor, ceiling, window), camera, furniture, decor, lights."""
    validate(cfg, name)
    rng = np.random.default_rng(seed)
    b = SceneBuilder(name, seed)
    room = cfg["room"]
    W, D, H = rng.uniform(*room["width"]), rng.uniform(*room["depth"]), rng.uniform(*room["height"])
    window = _shell(b, cfg, rng, W, D, H)
    cx, cy = _camera(b, cfg, rng, W, D)
    plan = _Floorplan(W, D, (cx, cy, 0.55), cfg["furniture"]["max_items"])
    lamp_lights = _furniture(b, cfg, rng, plan, name)
    _decor(b, cfg, rng, W, D, H, window)
    _lights(b, cfg, rng, W, D, H, window, lamp_lights)
    params = dict(cfg)
    params["derived"] = {"room": [round(W, 6), round(D, 6), round(H, 6)], "window_wall": -1 if window is None
                         else int(window[0])}
    return b.build(params, max_shapes(cfg))
