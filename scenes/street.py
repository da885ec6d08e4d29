"""Street: road, sidewalks, building facades with windows, parked cars, poles and trees.

Built for a KITTI-like rig: camera 0 is KITTI's rectified colour camera (1216 x 352 depth-
completion crop, fx = fy = 721.5377, cx = 609.5593, cy = 172.854), mounted 1.65 m above the road,
looking along the street (+x); `rig["lidar"]` is the Velodyne HDL-64E pose, 1.73 m high and
0.27 m behind the camera (KITTI set-up: Geiger et al., IJRR 2013), axes x forward, y left, z up.

World: z up, road surface z = 0, the road runs along x from x = -30 m to the street's end
(100-180 m ahead), where a row of buildings closes the view, so the camera sees ground, cars and
facades out to 80 m and beyond. y = 0 is the road centre; the ego car drives in the right lane
(y < 0). Parked cars line both curbs, a few cars stand in the oncoming lane; poles (street lights,
signs) and trees (trunk cylinder + one or two sphere crowns) stand on the sidewalks.
Lights: a sun (directional, elevation 15-70 deg) and a sky (constant, bluish).
"""

from __future__ import annotations

import numpy as np

from scenes import config as C
from scenes.builder import SceneBuilder
from scenes.cameras import jittered_intrinsics
from scenes.materials import sample_material
from scenes.nir_light import check_nir, nir_of
from scenes.scene import Scene
from scenes.transforms import camera_forward, pose, rot_x, rot_z

X_START = -30.0
CAR_BOXES, CAR_CYL = 3, 4  # body, cabin, roof; four wheels
STATIC_BOXES = 4 + 1  # two sidewalks, two curbs, closing building row
STATIC_RECTS = 1  # road surface


def validate(cfg: dict, scene: str) -> None:
    C.check_camera(cfg, scene, height=(0.3, 5.0))
    for k in ("pitch_deg", "yaw_deg", "roll_deg"):
        C.check_value(cfg, f"camera.{k}", 0.0, 45.0, scene)
    C.check_range(cfg, "camera.lidar_height", 0.3, 5.0, scene)
    C.check_value(cfg, "camera.lidar_behind", -5.0, 5.0, scene)
    C.check_range(cfg, "street.length", 20.0, 1000.0, scene)
    C.check_range(cfg, "street.lane_width", 2.5, 5.0, scene)
    C.check_range(cfg, "street.sidewalk_width", 0.5, 10.0, scene)
    C.check_range(cfg, "street.curb_height", 0.0, 0.4, scene)
    C.check_range(cfg, "street.building_width", 3.0, 100.0, scene)
    C.check_range(cfg, "street.building_height", 3.0, 200.0, scene)
    C.check_value(cfg, "street.parked_probability", 0.0, 1.0, scene)
    C.check_value(cfg, "street.tree_spacing", 2.0, 1000.0, scene)
    C.check_value(cfg, "street.pole_spacing", 2.0, 1000.0, scene)
    C.check_value(cfg, "street.window_range", 0.0, 1000.0, scene)
    C.check_value(cfg, "street.ribbon_window_probability", 0.0, 1.0, scene)
    for k in ("max_cars", "max_trees", "max_poles", "max_buildings", "max_windows", "max_markings"):
        C.check_value(cfg, k, 0, 100_000, scene)
    C.check_range(cfg, "oncoming_cars", 0, cfg["max_cars"], scene)
    C.check_range(cfg, "lights.sun_elevation_deg", 0.0, 90.0, scene)
    C.check_range(cfg, "lights.sun_irradiance", 0.0, 1e4, scene)
    C.check_range(cfg, "lights.sky_radiance", 0.0, 1e4, scene)
    check_nir(cfg, ("sun", "sky"), scene)


def max_shapes(cfg: dict) -> dict[str, int]:
    """Pool bound per shape kind (any seed): the `max_*` keys cap each object family."""
    cars, trees, poles = cfg["max_cars"], cfg["max_trees"], cfg["max_poles"]
    blds, wins, marks = cfg["max_buildings"], cfg["max_windows"], cfg["max_markings"]
    return {"box": STATIC_BOXES + cars * CAR_BOXES + 2 * poles + blds * 2 + wins, "cylinder": cars * CAR_CYL
            + poles + trees, "sphere": 2 * trees, "rectangle": STATIC_RECTS + marks, "mesh": 0,
            "mesh_vertices": 0, "mesh_faces": 0}


class _Caps:
    """Remaining budget per object family (the pool bound)."""

    def __init__(self, cfg: dict):
        self.left = {k: int(cfg[f"max_{k}"]) for k in ("cars", "trees", "poles", "buildings", "windows", "markings")}

    def take(self, k: str, n: int = 1) -> bool:
        if self.left[k] < n:
            return False
        self.left[k] -= n
        return True


def _car(b: SceneBuilder, rng, x: float, y: float, yaw: float) -> None:
    L, Wd = rng.uniform(3.8, 4.9), rng.uniform(1.7, 1.9)
    clearance = rng.uniform(0.15, 0.22)
    body_h = rng.uniform(0.55, 0.7)
    paint = sample_material("car_paint", rng)
    R = rot_z(yaw)

    def at(lx, ly, lz):
        p = R @ np.array([lx, ly, lz])
        return (x + p[0], y + p[1], p[2])

    body = b.box(at(0, 0, clearance + body_h / 2), (L, Wd, body_h), paint, "car", R=R, name="car_body")
    cab_l = rng.uniform(0.45, 0.6) * L
    cab_h = rng.uniform(0.42, 0.55)
    cab_x = rng.uniform(-0.15, 0.0) * L
    b.box(at(cab_x, 0, clearance + body_h + cab_h / 2), (cab_l, Wd * 0.9, cab_h), sample_material("car_glass", rng),
          "car", R=R, name="car_cabin", parent=body)
    b.box(at(cab_x, 0, clearance + body_h + cab_h + 0.02), (cab_l * 0.95, Wd * 0.88, 0.04), paint, "car", R=R,
          name="car_roof", parent=body)
    r = rng.uniform(0.3, 0.35)
    tyre = sample_material("tyre_rubber", rng)
    wheel_R = R @ rot_x(np.pi / 2)  # cylinder axis (local z) along the car's y
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.cylinder(at(sx * (L / 2 - 0.75), sy * (Wd / 2 - 0.1), r), r, 0.2, tyre, "car", R=wheel_R,
                       name="car_wheel", parent=body)


def _buildings(b, cfg, rng, caps, side: int, y_face: float, x_end: float, cam_x: float) -> None:
    """Contiguous buildings along one side; facade plane at |y| = y_face (+ setback)."""
    st = cfg["street"]
    x = X_START
    while x < x_end and caps.take("buildings"):
        w = min(rng.uniform(*st["building_width"]), x_end - x)
        h = rng.uniform(*st["building_height"])
        depth = 12.0
        setback = rng.uniform(0.0, 1.0) if rng.random() < 0.3 else 0.0
        yf = side * (y_face + setback)
        mat = sample_material("facade_plaster" if rng.random() < 0.65 else "brick", rng)
        bid = b.box((x + w / 2, yf + side * depth / 2, h / 2), (w, depth, h), mat, "building", name="building")
        # ground-floor entrance (dark, slightly proud of the facade)
        dw = min(rng.uniform(1.0, 2.5), w - 0.5)
        if dw > 0.5:
            b.box((x + rng.uniform(dw / 2 + 0.2, w - dw / 2 - 0.2), yf - side * 0.02, 1.15), (dw, 0.04, 2.3),
                  sample_material("glass_dark" if rng.random() < 0.5 else "furniture_wood", rng), "building",
                  name="entrance", parent=bid)
        # windows on the street facade, only within window_range of the camera (depth detail there)
        if abs(x + w / 2 - cam_x) < st["window_range"]:
            glass = sample_material("glass_dark", rng)
            floor_h = rng.uniform(2.8, 3.4)
            col = rng.uniform(2.0, 3.2)
            ww, wh = rng.uniform(0.9, 1.5), rng.uniform(1.2, 1.7)
            n_cols = int((w - 0.6) // col)
            n_floors = int((h - floor_h) // floor_h)
            x0 = x + (w - n_cols * col) / 2 + col / 2
            ribbon = rng.random() < st["ribbon_window_probability"]  # one glazing band per floor
            for f in range(n_floors):
                z = floor_h * (f + 1) + 0.9 + wh / 2
                if z + wh / 2 > h - 0.3 or n_cols < 1:
                    break
                if ribbon:
                    if caps.take("windows"):
                        b.box((x + w / 2, yf - side * 0.03, z), (n_cols * col - 0.6, 0.06, wh), glass, "window",
                              name="window_band", parent=bid)
                    continue
                for c in range(n_cols):
                    if not caps.take("windows"):
                        break
                    b.box((x0 + c * col, yf - side * 0.03, z), (ww, 0.06, wh), glass, "window", name="window",
                          parent=bid)
        x += w + (rng.uniform(0.0, 3.0) if rng.random() < 0.25 else 0.0)


def _road(b: SceneBuilder, cfg: dict, rng, caps: _Caps) -> dict:
    """Road, sidewalks with curbs and the dashed centre line; returns the street's dimensions."""
    st = cfg["street"]
    length = rng.uniform(*st["length"])
    x_end = length
    lane = rng.uniform(*st["lane_width"])
    half_road = lane + rng.uniform(1.8, 2.4)  # two lanes plus a parking strip each side
    sw = rng.uniform(*st["sidewalk_width"])
    curb_h = rng.uniform(*st["curb_height"])
    total = x_end - X_START

    b.rectangle(((X_START + x_end) / 2, 0.0, 0.0), (total, 2 * half_road), sample_material("asphalt", rng), "road",
                name="road")
    walk = sample_material("sidewalk_concrete", rng)
    curb = sample_material("curb_stone", rng)
    for side in (-1, 1):
        b.box(((X_START + x_end) / 2, side * (half_road + 0.15 + sw / 2), curb_h / 2), (total, sw, curb_h), walk,
              "sidewalk", name="sidewalk")
        b.box(((X_START + x_end) / 2, side * (half_road + 0.075), curb_h / 2 + 0.005), (total, 0.15, curb_h + 0.01),
              curb, "sidewalk", name="curb")
    # dashed centre line: 3 m dashes every 9 m
    paint = sample_material("road_paint", rng)
    xm = X_START + rng.uniform(0, 9)
    while xm + 3 < x_end and caps.take("markings"):
        b.rectangle((xm + 1.5, 0.0, 0.002), (3.0, 0.12), paint, "road_marking", name="lane_marking")
        xm += 9.0
    return {"x_end": x_end, "lane": lane, "half_road": half_road, "sw": sw, "curb_h": curb_h}


def _traffic(b: SceneBuilder, cfg: dict, rng, caps: _Caps, g: dict) -> None:
    """Parked cars along both curbs, then oncoming cars in the left lane."""
    st, x_end = cfg["street"], g["x_end"]
    park_y = g["half_road"] - 1.1
    for side in (-1, 1):
        x = X_START + rng.uniform(0, 6)
        while x < x_end - 8:
            gap = rng.uniform(0.6, 2.5)
            if rng.random() < st["parked_probability"] and caps.take("cars"):
                _car(b, rng, x + 2.5, side * park_y + rng.normal(0, 0.08), (0 if rng.random() < 0.8 else np.pi)
                     + rng.normal(0, 0.03))
                x += 5.0 + gap
            else:
                x += rng.uniform(3.0, 12.0)
    for _ in range(int(rng.integers(cfg["oncoming_cars"][0], cfg["oncoming_cars"][1] + 1))):
        if not caps.take("cars"):
            break
        x_hi = min(90.0, x_end - 10.0)
        _car(b, rng, rng.uniform(min(12.0, x_hi), x_hi), g["lane"] / 2 + rng.normal(0, 0.2),
             np.pi + rng.normal(0, 0.04))


def _poles(b: SceneBuilder, cfg: dict, rng, caps: _Caps, g: dict) -> None:
    """Street lights (pole, arm over the road, lamp head) and sign posts along both sidewalks."""
    st, x_end, curb_h = cfg["street"], g["x_end"], g["curb_h"]
    pole_mat = sample_material("pole_metal", rng)
    for side in (-1, 1):
        x = X_START + rng.uniform(0, st["pole_spacing"])
        y = side * (g["half_road"] + 0.5)
        while x < x_end and caps.take("poles"):
            if rng.random() < 0.6:
                h = rng.uniform(6.0, 8.0)
                pid = b.cylinder((x, y, curb_h + h / 2), 0.08, h, pole_mat, "pole", name="street_light")
                arm = rng.uniform(1.0, 2.0)
                b.box((x, y - side * arm / 2, curb_h + h - 0.05), (0.08, arm, 0.08), pole_mat, "pole", name="arm",
                      parent=pid)
                b.box((x, y - side * arm, curb_h + h - 0.12), (0.5, 0.25, 0.12), pole_mat, "pole", name="lamp_head",
                      parent=pid)
            else:
                h = rng.uniform(2.2, 3.0)
                pid = b.cylinder((x, y, curb_h + h / 2), 0.035, h, pole_mat, "pole", name="sign_post")
                b.box((x, y, curb_h + h - 0.35), (0.03, 0.6, 0.6), sample_material("road_paint", rng), "pole",
                      name="sign", parent=pid)
            x += st["pole_spacing"] * rng.uniform(0.7, 1.3)


def _trees(b: SceneBuilder, cfg: dict, rng, caps: _Caps, g: dict) -> None:
    """Trees (trunk and one or two crowns) along the sidewalks; some sides have none."""
    st, x_end, curb_h, sw = cfg["street"], g["x_end"], g["curb_h"], g["sw"]
    bark, leaves = sample_material("tree_bark", rng), sample_material("vegetation", rng)
    for side in (-1, 1):
        if rng.random() < 0.3:
            continue
        x = X_START + rng.uniform(0, st["tree_spacing"])
        y = side * (g["half_road"] + 0.15 + min(sw / 2, 1.5))
        while x < x_end and caps.take("trees"):
            trunk_h = rng.uniform(2.0, 4.0)
            r = rng.uniform(0.1, 0.25)
            tid = b.cylinder((x, y, curb_h + trunk_h / 2), r, trunk_h, bark, "vegetation", name="tree_trunk")
            cr = rng.uniform(1.2, 2.8)
            b.sphere((x, y, curb_h + trunk_h + 0.6 * cr), cr, leaves, "vegetation", name="crown", parent=tid)
            if rng.random() < 0.5:
                cr2 = cr * rng.uniform(0.6, 0.85)
                b.sphere((x + rng.uniform(-0.5, 0.5) * cr, y + rng.uniform(-0.3, 0.3) * cr,
                          curb_h + trunk_h + 0.6 * cr + cr * rng.uniform(0.4, 0.8)), cr2, leaves, "vegetation",
                         name="crown", parent=tid)
            x += st["tree_spacing"] * rng.uniform(0.6, 1.4)


def _ego_rig(b: SceneBuilder, cfg: dict, rng, g: dict, cam_x: float) -> None:
    """The ego camera in the right lane at x = cam_x, and the LiDAR above and behind it (rig "lidar")."""
    cam = cfg["camera"]
    y_ego = -g["lane"] / 2 + rng.normal(0, 0.15)
    yaw = np.deg2rad(rng.uniform(-cam["yaw_deg"], cam["yaw_deg"]))
    pitch = np.deg2rad(rng.uniform(-cam["pitch_deg"], cam["pitch_deg"]))
    roll = np.deg2rad(rng.uniform(-cam["roll_deg"], cam["roll_deg"]))
    ch = rng.uniform(*cam["height"])
    T_cam = camera_forward((cam_x, y_ego, ch), yaw, pitch, roll)
    K = jittered_intrinsics(cam["intrinsics"], cfg["width"], cfg["height"], rng, cam["focal_jitter"],
                            cam["principal_jitter_px"])
    b.camera("rgb", K, T_cam, cfg["width"], cfg["height"], cam["near"], cam["far"])
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    lh = rng.uniform(*cam["lidar_height"])
    b.rig["lidar"] = pose((cam_x - cam["lidar_behind"] * fwd[0], y_ego - cam["lidar_behind"] * fwd[1], lh), rot_z(yaw))


def _sun_and_sky(b: SceneBuilder, cfg: dict, rng) -> float:
    """A directional sun (travelling along its pose's +z) and a constant sky; returns the elevation (rad)."""
    li = cfg["lights"]
    el = np.deg2rad(rng.uniform(*li["sun_elevation_deg"]))
    az = rng.uniform(0, 2 * np.pi)
    travel = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    z = travel
    xa = np.cross(z, [0.0, 0.0, 1.0])
    xa = xa / np.linalg.norm(xa) if np.linalg.norm(xa) > 1e-9 else np.array([1.0, 0, 0])
    ya = np.cross(z, xa)
    E = rng.uniform(*li["sun_irradiance"])
    sun = (E, E * 0.96, E * 0.88)
    b.light("directional", pose((0, 0, 0), np.column_stack([xa, ya, z])), sun, nir=nir_of(cfg, "sun", sun))
    S = rng.uniform(*li["sky_radiance"])
    sky = (S * 0.75, S * 0.87, S)
    b.light("constant", np.eye(4), sky, nir=nir_of(cfg, "sky", sky))
    return el


def generate(name: str, seed: int, cfg: dict) -> Scene:
    """A street seen from a car. The steps run in this order, each drawing from one generator seeded
    by `seed` (the order is part of the output: a new step goes at the end): road, buildings on both
    sides and the row closing the street, traffic, poles, trees, ego camera and LiDAR rig, sun and sky."""
    validate(cfg, name)
    rng = np.random.default_rng(seed)
    b = SceneBuilder(name, seed)
    caps = _Caps(cfg)
    g = _road(b, cfg, rng, caps)
    cam_x = 0.0
    facade_y = g["half_road"] + 0.15 + g["sw"]
    for side in (-1, 1):
        _buildings(b, cfg, rng, caps, side, facade_y, g["x_end"], cam_x)
    b.box((g["x_end"] + 6.0, 0.0, 12.0), (12.0, 2 * facade_y + 60.0, rng.uniform(8.0, 30.0)),
          sample_material("facade_plaster", rng), "building", name="building_end")
    _traffic(b, cfg, rng, caps, g)
    _poles(b, cfg, rng, caps, g)
    _trees(b, cfg, rng, caps, g)
    _ego_rig(b, cfg, rng, g, cam_x)
    el = _sun_and_sky(b, cfg, rng)
    params = dict(cfg)
    params["derived"] = {"street_length": round(float(g["x_end"]), 6),
                         "sun_elevation_deg": round(float(np.rad2deg(el)), 6)}
    return b.build(params, max_shapes(cfg))
