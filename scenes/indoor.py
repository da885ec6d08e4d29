"""Indoor room: walls, floor, ceiling, a window and furniture built from primitives.

The room spans [0, W] x [0, D] x [0, H] (inner faces; walls, floor and ceiling are 0.1 m thick
boxes outside it; doors and pictures hang just in front of the walls' inner faces). A window is an
opening in one wall (the wall is built from four boxes around it, plus a frame); a bright area
emitter 5 mm outside the wall's outer face, covering the opening inside the frame, facing in, stands
in for the sky. Ceiling lamps are area emitters 1 mm below a thin white fixture box (so a G-buffer
that stops at the emitter and one that ignores it differ by 1 mm); a floor lamp's light is a
downward-facing panel 1 mm below its shade (a diffuser in the shade's open bottom). The room is
closed (no environment light reaches inside except through the window, which the sky panel covers),
so there is no constant environment term: it would only cost light samples that are always
occluded. Each light's sampling weight is its emitted power (radiance x area), so the path
tracer spends its light samples where the light is (docs/mitsuba.md sec. 12).

Furniture (`scenes.furniture`; all boxes / cylinders / spheres): tables with chairs around them, shelves against walls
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
from scenes import furniture as F
from scenes.builder import SceneBuilder
from scenes.cameras import jittered_intrinsics
from scenes.materials import sample_material
from scenes.nir_light import check_nir, nir_of
from scenes.scene import Light, Scene
from scenes.transforms import camera_forward, pose, rot_x

WALL_T = 0.1
WINDOW_FRAME_W = 0.05  # metres: width of the window frame's boards, inside the opening
# boxes of the shell: floor, ceiling, 4 walls of which one may be split into 4 around the window,
# window frame (4), door (1), ceiling-lamp fixtures (counted from lights.ceiling_lamps)
SHELL_BOXES = 2 + 3 + 4 + 4 + 1
TABLE_BOXES, TABLE_CYL = 1, 4
CHAIR_BOXES, CHAIR_CYL = 2, 4
SHELF_BOXES_BASE = 3  # two sides + back; plus one board per level
SOFA_BOXES = 4 + 3  # base, back, 2 arms, up to 3 cushions
LAMP_CYL = 3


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
    check_nir(cfg, ("ceiling_lamps", "window", "floor_lamps", "sun"), scene)
    if "sun_probability" in cfg["lights"]:  # keys added with the sun (configs made before have none)
        C.check_value(cfg, "lights.sun_probability", 0.0, 1.0, scene)
        C.check_range(cfg, "lights.sun_elevation_deg", 1.0, 89.0, scene)
        C.check_range(cfg, "lights.sun_azimuth_deg", -89.0, 89.0, scene)
        C.check_range(cfg, "lights.sun_irradiance", 0.0, 1e5, scene)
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
        fw = WINDOW_FRAME_W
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
    # wall k's inner face: y = 0, x = W, y = D, x = 0 for k = 0..3; "in front" points into the room
    if k == 0:
        return b.box((u, offset, z), (lu, thick, lz), mat, sem, name=name, parent=parent)
    if k == 1:
        return b.box((W - offset, u, z), (thick, lu, lz), mat, sem, name=name, parent=parent)
    if k == 2:
        return b.box((u, D - offset, z), (lu, thick, lz), mat, sem, name=name, parent=parent)
    return b.box((offset, u, z), (thick, lu, lz), mat, sem, name=name, parent=parent)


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


def _furniture(b: SceneBuilder, cfg: dict, rng, plan: F.Floorplan, name: str) -> list:
    """Sofas, shelves, tables (with chairs and items), the user's asset furniture, floor lamps;
    returns the floor lamps' light positions."""
    fur = cfg["furniture"]
    for _ in range(int(rng.integers(fur["sofas"][0], fur["sofas"][1] + 1))):
        F.sofa(b, cfg, rng, plan)
    for _ in range(int(rng.integers(fur["shelves"][0], fur["shelves"][1] + 1))):
        F.shelf(b, cfg, rng, plan)
    for _ in range(int(rng.integers(fur["tables"][0], fur["tables"][1] + 1))):
        F.table(b, cfg, rng, plan)
    lib = assets.library(cfg, name, "furniture")  # the user's furniture (drawn only when folders are given)
    if lib is not None:
        for _ in range(int(rng.integers(cfg["assets"]["count"][0], cfg["assets"]["count"][1] + 1))):
            F.asset_piece(b, rng, plan, lib)
    lamp_lights = []
    for _ in range(int(rng.integers(fur["floor_lamps"][0], fur["floor_lamps"][1] + 1))):
        spot = F.floor_lamp(b, cfg, rng, plan)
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


def _power_weight(radiance, area: float) -> float:
    """Sampling weight of an area light: its emitted power up to pi (luminance of the radiance x area)."""
    r, g, b = radiance
    return max((0.2126 * r + 0.7152 * g + 0.0722 * b) * area, 1e-9)


def _lights(b: SceneBuilder, cfg: dict, rng, W: float, D: float, H: float, window, lamp_lights: list) -> int | None:
    """Ceiling panels (emitter 1 mm below a white fixture), the window's sky, floor lamps (module docstring);
    returns the index of the window's sky in `b.lights` (None without a window)."""
    i_sky = None
    li = cfg["lights"]
    fixture = sample_material("white_laminate", rng)
    down = np.diag([1.0, -1.0, -1.0])
    for _ in range(int(rng.integers(li["ceiling_lamps"][0], li["ceiling_lamps"][1] + 1))):
        s = rng.uniform(0.3, 0.6)
        x, y = rng.uniform(s, W - s), rng.uniform(s, D - s)
        b.box((x, y, H - 0.02), (s + 0.04, s + 0.04, 0.04), fixture, "lamp", name="ceiling_lamp")
        L = rng.uniform(*li["lamp_radiance"])
        warm = rng.uniform(0.85, 1.0)  # 2700-4000 K: redder than neutral
        rad = (L, L * (0.85 + 0.15 * warm), L * warm * 0.8)
        b.light("area", pose((x, y, H - 0.041), down), rad, (s, s), weight=_power_weight(rad, s * s),
                nir=nir_of(cfg, "ceiling_lamps", rad))
    if window is not None:
        k, c, sill, ww, wh = window
        L = rng.uniform(*li["window_radiance"])
        sky = (0.8 * L, 0.9 * L, L)  # bluish daylight
        zc = sill + wh / 2
        # 5 mm outside the wall's outer face, just larger than the frame's clear opening: every ray that
        # leaves the room through the window meets it, and few light samples land behind the frame
        out = WALL_T + 0.005
        sx, sy = ww - 2 * WINDOW_FRAME_W + 0.02, wh - 2 * WINDOW_FRAME_W + 0.02
        # rectangle normal (+z local) must point into the room
        if k == 0:
            T = pose((c, -out, zc), rot_x(-np.pi / 2))
        elif k == 1:
            T = pose((W + out, c, zc), np.array([[0, 0, -1.0], [-1.0, 0, 0], [0, 1.0, 0]]))
        elif k == 2:
            T = pose((c, D + out, zc), rot_x(np.pi / 2))
        else:
            T = pose((-out, c, zc), np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]]))
        i_sky = len(b.lights)
        b.light("area", T, sky, (sx, sy), weight=_power_weight(sky, sx * sy), nir=nir_of(cfg, "window", sky))
    for x, y, z_bottom, r_shade in lamp_lights:
        # on-axis intensity I (W/sr) from a square diffuser inscribed in the shade's bottom: L = I / area
        inten = rng.uniform(*li["floor_lamp_intensity"])
        side = r_shade * np.sqrt(2.0)
        rad = tuple(inten * f / (side * side) for f in (1.0, 0.85, 0.65))
        b.light("area", pose((x, y, z_bottom - 0.001), down), rad, (side, side),
                weight=_power_weight(rad, side * side), nir=nir_of(cfg, "floor_lamps", rad))
    return i_sky


_OUTWARD = {0: (0.0, -1.0, 0.0), 1: (1.0, 0.0, 0.0), 2: (0.0, 1.0, 0.0), 3: (-1.0, 0.0, 0.0)}  # window wall normals


def _sun(b: SceneBuilder, cfg: dict, rng, window, i_sky: int | None) -> None:
    """With probability `lights.sun_probability` (when the room has a window), a sun shining in through it:
    a directional light from outside the window wall, `sun_elevation_deg` above the horizon and
    `sun_azimuth_deg` off the wall's normal, of visible irradiance `sun_irradiance`. Mitsuba's shadow rays
    stop at emitter panels, so the window's sky panel would shade the room from it: with a sun, that sky
    becomes a constant environment of the same radiance, which the closed room lets in through the
    opening only. Without the keys, or at probability 0, nothing is drawn (rooms as before)."""
    li = cfg["lights"]
    p = float(li.get("sun_probability", 0.0))
    if window is None or i_sky is None or p <= 0 or rng.random() >= p:
        return
    el = np.deg2rad(rng.uniform(*li["sun_elevation_deg"]))
    az = np.deg2rad(rng.uniform(*li["sun_azimuth_deg"]))
    inward = -np.asarray(_OUTWARD[window[0]])
    c, s_ = np.cos(az), np.sin(az)
    h = np.array([c * inward[0] - s_ * inward[1], s_ * inward[0] + c * inward[1], 0.0])
    z = np.cos(el) * h + np.array([0.0, 0.0, -np.sin(el)])  # the direction the sunlight travels
    xa = np.cross(z, [0.0, 0.0, 1.0])
    xa /= np.linalg.norm(xa)
    E = rng.uniform(*li["sun_irradiance"])
    sun = (E, E * 0.96, E * 0.88)
    area = window[3] * window[4]
    sky = b.lights[i_sky]
    b.lights[i_sky] = Light("constant", np.eye(4), sky.radiance, weight=sky.weight, nir=sky.nir)
    b.light("directional", pose((0, 0, 0), np.column_stack([xa, np.cross(z, xa), z])), sun,
            weight=_power_weight(sun, area * np.sin(el)), nir=nir_of(cfg, "sun", sun))


def generate(name: str, seed: int, cfg: dict) -> Scene:
    """One furnished room. The steps run in this order, each drawing from one generator seeded by
    `seed` (the order is part of the output: a new step goes at the end): room size, shell (walls,
    floor, ceiling, window), camera, furniture, decor, lights, sun."""
    validate(cfg, name)
    rng = np.random.default_rng(seed)
    b = SceneBuilder(name, seed)
    room = cfg["room"]
    W, D, H = rng.uniform(*room["width"]), rng.uniform(*room["depth"]), rng.uniform(*room["height"])
    window = _shell(b, cfg, rng, W, D, H)
    cx, cy = _camera(b, cfg, rng, W, D)
    plan = F.Floorplan(W, D, (cx, cy, 0.55), cfg["furniture"]["max_items"])
    lamp_lights = _furniture(b, cfg, rng, plan, name)
    _decor(b, cfg, rng, W, D, H, window)
    i_sky = _lights(b, cfg, rng, W, D, H, window, lamp_lights)
    _sun(b, cfg, rng, window, i_sky)
    params = dict(cfg)
    params["derived"] = {"room": [round(W, 6), round(D, 6), round(H, 6)], "window_wall": -1 if window is None
                         else int(window[0])}
    return b.build(params, max_shapes(cfg))
