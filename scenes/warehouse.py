"""Warehouse picking cell: a top-down RGB-D rig above a conveyor, tote or pallet of parcels.

Modelled on the paper's deployment cell (Supp. "Real-World Industrial Deployment"): a Vzense
DS77C Pro ToF camera (640 x 480 depth) looking down at incoming packages, with an RGB camera beside
it. Camera 0 is the RGB camera (its depth is the ground truth); `rig["tof"]` is the ToF optical
centre, offset by a small baseline along the camera's x axis with the same orientation.

Intrinsics default to a pinhole with a 70 deg horizontal field of view at 640 x 480
(fx = fy = 320 / tan(35 deg) = 457 px); the DS77C Pro datasheet gives about 70 x 50 deg for the ToF
(*approximate*: square pixels are assumed, which gives ~55 deg vertically).

Layout: world z up, floor at z = 0, the support (conveyor belt top, tote floor or pallet deck)
centred on the world origin with its long axis along x. Packages are packed with
`scenes.packing.HeightmapPacker` so they touch and stack; boxes carry tape strips and labels as
thin rectangles 0.3 mm / 0.6 mm above their top face; bags carry conforming label meshes.
With `assets.folders` set, a share `assets.weight` of the packages are the user's meshes (`scenes.assets`),
packed like boxes with their own footprint and height.
Lights: overhead LED panels (area lights facing down, above the camera so never in view) plus a
dim constant ambient term standing in for light bounced off the hall.
"""

from __future__ import annotations

import numpy as np

from scenes import assets
from scenes import config as C
from scenes.builder import SceneBuilder
from scenes.cameras import jittered_intrinsics
from scenes.materials import sample_material
from scenes.nir_light import check_nir, nir_of
from scenes.packages import (
    BAG_NU,
    BAG_NV,
    SIZE_CLASSES,
    bag_dims,
    bag_label_mesh,
    bag_mesh,
    box_dims,
    random_bag,
)
from scenes.packing import HeightmapPacker
from scenes.scene import Scene
from scenes.transforms import camera_top_down, pose, rot_z

SUPPORTS = ("conveyor", "tote", "pallet")
CELL_BOXES = 20  # structure boxes of the largest support variant (pallet: 7 + 3 + 9) + a column
CELL_RECTANGLES = 3  # floor + up to two floor markings
LABEL_LIFT, TAPE_LIFT = 0.0006, 0.0003  # m above a box top: label over tape over cardboard
CROSS_TAPE_SHARE = 4  # at most max_packages // 4 boxes get a second, crossing tape strip (pool bound)


def validate(cfg: dict, scene: str) -> None:
    C.check_camera(cfg, scene, height=(0.3, 10.0))
    C.check_value(cfg, "camera.xy_jitter", 0.0, 1.0, scene)
    C.check_value(cfg, "camera.tilt_deg", 0.0, 30.0, scene)
    C.check_value(cfg, "camera.yaw_jitter_deg", 0.0, 180.0, scene)
    C.check_range(cfg, "camera.tof_baseline", 0.0, 0.5, scene)
    C.check_weights(cfg, "support.weights", scene, valid=SUPPORTS)
    C.check_range(cfg, "support.conveyor_width", 0.3, 2.0, scene)
    C.check_range(cfg, "support.conveyor_height", 0.2, 1.5, scene)
    C.check_range(cfg, "support.tote_length", 0.3, 1.2, scene)
    C.check_range(cfg, "support.tote_width", 0.2, 1.0, scene)
    C.check_range(cfg, "support.tote_depth", 0.05, 0.6, scene)
    lo, hi = C.check_range(cfg, "packages.count", 0, 10_000, scene)
    mx = cfg["max_packages"]
    if not 0 <= hi <= mx:
        raise C.SceneConfigError(f"{scene}: config key 'packages.count' upper bound {hi} exceeds 'max_packages' {mx}")
    C.check_value(cfg, "packages.max_pile_height", 0.01, 5.0, scene)
    if cfg["packages"]["max_pile_height"] > cfg["camera"]["height"][0] - cfg["camera"]["near"]:
        raise C.SceneConfigError(f"{scene}: config key 'packages.max_pile_height' must stay below the lowest camera "
                                 f"height 'camera.height'[0] minus 'camera.near'")
    for key in ("black_fraction", "bag_fraction", "label_probability", "tape_probability", "stack_probability"):
        C.check_value(cfg, f"packages.{key}", 0.0, 1.0, scene)
    C.check_weights(cfg, "packages.class_weights", scene, valid=SIZE_CLASSES)
    C.check_range(cfg, "lights.panels", 1, 8, scene)
    C.check_range(cfg, "lights.panel_radiance", 0.0, 1e4, scene)
    C.check_range(cfg, "lights.ceiling_clearance", 0.1, 10.0, scene)
    C.check_range(cfg, "lights.ambient", 0.0, 100.0, scene)
    check_nir(cfg, ("panels", "ambient"), scene)
    if "assets" in cfg:
        C.check_value(cfg, "assets.weight", 0.0, 1.0, scene)
        assets.library(cfg, scene, "package")  # loads and checks every asset (errors name the file)


def max_shapes(cfg: dict) -> dict[str, int]:
    """Pool bound per shape kind for this config (any seed): each package is one box or one bag
    mesh, plus up to one label (rectangle on a box, mesh on a bag) and one tape strip (rectangle);
    at most max_packages // 4 boxes carry a second, crossing strip."""
    n = int(cfg["max_packages"])
    lib = assets.library(cfg, "warehouse", "package")  # an asset package is one mesh without a label
    return {"box": CELL_BOXES + n, "cylinder": 0, "sphere": 0,
            "rectangle": CELL_RECTANGLES + 2 * n + n // CROSS_TAPE_SHARE,
            "mesh": 2 * n, "mesh_vertices": max(BAG_NU * BAG_NV + (BAG_NU - 2) * (BAG_NV - 2),
                                                lib.max_vertices if lib else 0),
            "mesh_faces": max(4 * (BAG_NU - 1) * (BAG_NV - 1), lib.max_faces if lib else 0)}


def _choice(weights: dict[str, float], rng: np.random.Generator) -> str:
    keys = sorted(weights)
    p = np.array([weights[k] for k in keys], np.float64)
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


def _build_conveyor(b: SceneBuilder, cfg: dict, rng) -> tuple[float, float, float]:
    """Belt + side rails + legs + a machine guard; returns (support top z, pack length, pack width)."""
    s = cfg["support"]
    width = rng.uniform(*s["conveyor_width"])
    top = rng.uniform(*s["conveyor_height"])
    length = 6.0
    belt = sample_material("conveyor_rubber", rng)
    steel = sample_material("steel_frame", rng)
    b.box((0, 0, top - 0.025), (length, width, 0.05), belt, "conveyor", name="belt")
    rail_h = rng.uniform(0.06, 0.14)
    for side in (-1, 1):
        b.box((0, side * (width / 2 + 0.03), top - 0.08 + rail_h / 2), (length, 0.06, rail_h), steel, "structure",
              name="side_rail")
    for sx in (-1.4, 1.4):
        for side in (-1, 1):
            b.box((sx, side * (width / 2 + 0.03), (top - 0.08) / 2), (0.06, 0.06, top - 0.08), steel, "structure",
                  name="leg")
    guard = sample_material("painted_metal", rng)
    gy = rng.choice([-1, 1]) * (width / 2 + rng.uniform(0.4, 0.9))
    b.box((rng.uniform(-0.8, 0.8), gy, 0.6), (rng.uniform(0.6, 1.5), 0.05, 1.2), guard, "structure", name="guard")
    return top, rng.uniform(1.2, 1.8), width - 0.04


def _build_tote(b: SceneBuilder, cfg: dict, rng) -> tuple[float, float, float]:
    """A plastic tote on a steel stand; returns (tote floor z, interior length, interior width)."""
    s = cfg["support"]
    L, W, D = rng.uniform(*s["tote_length"]), rng.uniform(*s["tote_width"]), rng.uniform(*s["tote_depth"])
    t = 0.012
    stand_top = rng.uniform(0.55, 0.8)
    steel = sample_material("steel_frame", rng)
    b.box((0, 0, stand_top - 0.02), (L + 0.3, W + 0.3, 0.04), steel, "structure", name="stand_top")
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.box((sx * (L / 2 + 0.1), sy * (W / 2 + 0.1), (stand_top - 0.04) / 2), (0.05, 0.05, stand_top - 0.04),
                  steel, "structure", name="stand_leg")
    plastic = sample_material("tote_plastic", rng)
    tote = b.box((0, 0, stand_top + t / 2), (L, W, t), plastic, "tote", name="tote_floor")
    for side in (-1, 1):
        b.box((side * (L / 2 - t / 2), 0, stand_top + D / 2), (t, W, D), plastic, "tote", name="tote_wall", parent=tote)
        b.box((0, side * (W / 2 - t / 2), stand_top + D / 2), (L - 2 * t, t, D), plastic, "tote", name="tote_wall",
              parent=tote)
    return stand_top + t, L - 2 * t - 0.004, W - 2 * t - 0.004


def _build_pallet(b: SceneBuilder, cfg: dict, rng) -> tuple[float, float, float]:
    """EUR-style pallet (1.2 x 0.8 m, 144 mm high) on the floor; returns (deck top z, 1.2, 0.8)."""
    wood = sample_material("pallet_wood", rng)
    L, W = 1.2, 0.8
    n_top = int(rng.integers(5, 8))
    # boards at least 1 cm apart: wider boards would overlap their neighbours in one plane (ambiguous ids)
    board_w = min(rng.uniform(0.09, 0.145), W / n_top - 0.01)
    deck = 0.144
    ys = np.linspace(-W / 2 + board_w / 2, W / 2 - board_w / 2, n_top)
    first = 0
    for y in ys:
        iid = b.box((0, y, deck - 0.011), (L, board_w, 0.022), wood, "pallet", name="deck_board", parent=first)
        first = first or iid
    for y in (-W / 2 + 0.05, 0.0, W / 2 - 0.05):
        b.box((0, y, 0.011), (L, 0.1, 0.022), wood, "pallet", name="bottom_board", parent=first)
        for x in (-L / 2 + 0.05, 0.0, L / 2 - 0.05):
            b.box((x, y, 0.022 + 0.05), (0.1, 0.1, 0.1), wood, "pallet", name="block", parent=first)
    return deck, L, W


def _material_for(kind: str, black: bool, rng) -> str:
    if kind == "box":
        if black:
            return "black_cardboard" if rng.random() < 0.7 else "black_plastic_wrap"
        return "brown_cardboard" if rng.random() < 0.85 else "white_cardboard"
    if black:
        return "black_poly_mailer"
    return "grey_poly_mailer" if rng.random() < 0.5 else "colored_poly_mailer"


def _add_box_package(b: SceneBuilder, cfg: dict, rng, T: np.ndarray, dims, black: bool, allow_cross: bool) -> bool:
    """Box + tape strip(s) + label; returns whether a cross tape strip was added."""
    cross = False
    p = cfg["packages"]
    sx, sy, sz = dims
    mat = sample_material(_material_for("box", black, rng), rng)
    pkg = b.add("box", T @ pose((0, 0, sz / 2)), dims, mat, "box_package", name="box")
    top = sz
    if rng.random() < p["tape_probability"]:
        tape = sample_material(("packing_tape", "packing_tape", "white_tape", "black_tape")[int(rng.integers(4))], rng)
        tw = min(0.048, 0.4 * sy)
        b.add("rectangle", T @ pose((0, 0, top + TAPE_LIFT)), (sx, tw, 0.0), tape, "tape", name="tape", parent=pkg)
        if rng.random() < 0.25 and allow_cross:  # cross tape
            cross = True
            b.add("rectangle", T @ pose((0, 0, top + TAPE_LIFT * 0.5)), (min(0.048, 0.4 * sx), sy, 0.0), tape, "tape",
                  name="tape", parent=pkg)
    if rng.random() < p["label_probability"]:
        lab = sample_material("white_label", rng)
        lx = min(0.15, 0.8 * sx) * rng.uniform(0.6, 1.0)
        ly = min(0.10, 0.8 * sy) * rng.uniform(0.6, 1.0)
        ox = rng.uniform(-(sx - lx) / 2, (sx - lx) / 2)
        oy = rng.uniform(-(sy - ly) / 2, (sy - ly) / 2)
        b.add("rectangle", T @ pose((ox, oy, top + LABEL_LIFT)), (lx, ly, 0.0), lab, "label", name="label",
              parent=pkg)
    return cross


def _add_bag_package(b: SceneBuilder, cfg: dict, rng, T: np.ndarray, bag, black: bool) -> None:
    mat = sample_material(_material_for("bag", black, rng), rng)
    v, f = bag_mesh(bag)
    pkg = b.mesh(T, v, f, mat, "poly_bag", name="poly_bag")
    if rng.random() < cfg["packages"]["label_probability"]:
        lab = sample_material("white_label", rng)
        lx = min(0.15, 0.6 * 2 * bag.a) * rng.uniform(0.6, 1.0)
        ly = min(0.10, 0.6 * 2 * bag.b) * rng.uniform(0.6, 1.0)
        shift = (int(rng.integers(-1, 2)), int(rng.integers(-1, 2)))
        lv, lf = bag_label_mesh(v, lx, ly, shift)
        b.mesh(T, lv, lf, lab, "label", name="bag_label", parent=pkg)


def _add_packages(b: SceneBuilder, cfg: dict, rng, support: str, top_z: float, pack_l: float, pack_w: float,
                  lib: assets.AssetLibrary | None = None) -> int:
    p = cfg["packages"]
    n = int(rng.integers(p["count"][0], p["count"][1] + 1))
    packer = HeightmapPacker(pack_l, pack_w)
    # per-scene class mix around the configured weights (some scenes mostly small parcels, some big)
    keys = sorted(p["class_weights"])
    alpha = np.array([p["class_weights"][k] for k in keys], np.float64)
    alpha = 4.0 * alpha / alpha.sum()
    mix = rng.dirichlet(np.where(alpha > 0, alpha, 1.0)) * (alpha > 0)
    mix_w = {k: float(w) for k, w in zip(keys, mix)}
    if sum(mix_w.values()) <= 0:
        mix_w = dict(p["class_weights"])
    placed = 0
    cross_left = cfg["max_packages"] // CROSS_TAPE_SHARE
    for _ in range(n):
        # fixed draw order per package, whatever happens to it
        size_class = _choice(mix_w, rng)
        # poly mailers are flat: a bag whose smallest edge exceeds 30 cm would be a sack, so large
        # parcels are always boxes (the bag draw is still made, keeping the draw order fixed)
        is_bag = rng.random() < p["bag_fraction"] and size_class != "large"
        black = rng.random() < p["black_fraction"]
        stack = rng.random() < p["stack_probability"]
        if support == "conveyor":
            theta = rng.uniform(0, np.pi)
        else:  # hand-loaded tote/pallet: roughly aligned with its edges
            theta = rng.integers(2) * np.pi / 2 + rng.normal(0.0, 0.06)
        # an imported asset instead, at the configured weight (drawn only when assets are configured, so
        # procedural-only scenes keep their draw sequence)
        asset = lib.choose(rng) if lib is not None and rng.random() < cfg["assets"]["weight"] else None
        if asset is not None:
            dims = asset.extent
        elif is_bag:
            bag = random_bag(*bag_dims(size_class, rng), rng)
            dims = (2 * bag.a, 2 * bag.b, bag.max_height)
        else:
            dims = box_dims(size_class, rng)
        spot = packer.place(dims[0], dims[1], theta, rng, allow_stack=stack, height=dims[2],
                            max_top=p["max_pile_height"])
        if spot is None:
            continue
        packer.mark(spot, dims[0], dims[1], dims[2], stackable=asset.stackable if asset else not is_bag)
        T = pose((spot.x, spot.y, top_z + spot.level), rot_z(spot.theta))
        if asset is not None:
            b.mesh(T, asset.vertices, asset.faces, asset.draw_material(rng), asset.semantic, name=asset.name,
                   uv=asset.uv)
        elif is_bag:
            _add_bag_package(b, cfg, rng, T, bag, black)
        else:
            cross_left -= _add_box_package(b, cfg, rng, T, dims, black, allow_cross=cross_left > 0)
        placed += 1
    return placed


def _floor_extras(b: SceneBuilder, rng) -> None:
    """Safety markings beside the support and, half the time, a hall column in the periphery."""
    for _ in range(int(rng.integers(0, 3))):
        y = rng.choice([-1, 1]) * rng.uniform(0.7, 1.6)
        b.rectangle((0, y, 0.0005), (8.0, rng.uniform(0.05, 0.1)), sample_material("floor_paint_yellow", rng),
                    "floor", name="floor_marking")
    if rng.random() < 0.5:
        b.box((rng.choice([-1, 1]) * rng.uniform(1.8, 2.5), rng.choice([-1, 1]) * rng.uniform(1.5, 2.2), 3.0),
              (0.3, 0.3, 6.0), sample_material("painted_metal", rng), "structure", name="column")


def _camera_and_tof(b: SceneBuilder, cfg: dict, rng, top_z: float) -> None:
    """The top-down RGB camera above the support, and the ToF beside it (rig "tof", a small baseline
    along the camera's x axis, same orientation)."""
    cam = cfg["camera"]
    K = jittered_intrinsics(cam["intrinsics"], cfg["width"], cfg["height"], rng, cam["focal_jitter"],
                            cam["principal_jitter_px"])
    h = rng.uniform(*cam["height"])
    xy = rng.uniform(-cam["xy_jitter"], cam["xy_jitter"], size=2)
    yaw = rng.integers(4) * np.pi / 2 + np.deg2rad(rng.uniform(-cam["yaw_jitter_deg"], cam["yaw_jitter_deg"]))
    tilt = np.deg2rad(rng.uniform(-cam["tilt_deg"], cam["tilt_deg"], size=2))
    T_cam = camera_top_down((xy[0], xy[1], top_z + h), yaw, tilt[0], tilt[1])
    b.camera("rgb", K, T_cam, cfg["width"], cfg["height"], cam["near"], cam["far"])
    baseline = rng.uniform(*cam["tof_baseline"])
    b.rig["tof"] = T_cam @ pose((baseline, 0.0, 0.0))


def _lights(b: SceneBuilder, cfg: dict, rng, top_z: float) -> None:
    """LED ceiling panels above the highest camera, facing down, plus a constant ambient term."""
    lights, cam = cfg["lights"], cfg["camera"]
    ceiling = top_z + cam["height"][1] + rng.uniform(*lights["ceiling_clearance"])
    n_panels = int(rng.integers(lights["panels"][0], lights["panels"][1] + 1))
    down = np.diag([1.0, -1.0, -1.0])  # rectangle normal +z -> emits toward -z (down)
    for _ in range(n_panels):
        c = (rng.uniform(-1.5, 1.5), rng.uniform(-1.2, 1.2), ceiling)
        size = (1.2, 0.3) if rng.random() < 0.5 else (0.6, 0.6)
        warm = rng.uniform(0.92, 1.08)  # 4000-6500 K LED white, as a small red/blue tilt
        L = rng.uniform(*lights["panel_radiance"])
        rad = (L * warm, L, L / warm)
        b.light("area", pose(c, rot_z(rng.uniform(0, np.pi)) @ down), rad, size, nir=nir_of(cfg, "panels", rad))
    amb = rng.uniform(*lights["ambient"])
    b.light("constant", np.eye(4), (amb, amb, amb), nir=nir_of(cfg, "ambient", (amb, amb, amb)))


def generate(name: str, seed: int, cfg: dict) -> Scene:
    """One picking cell seen top-down. The steps run in this order, each drawing from one generator
    seeded by `seed` (the order is part of the output: a new step goes at the end): floor, support
    (conveyor, tote or pallet), floor extras, packages, camera and ToF rig, lights."""
    validate(cfg, name)
    rng = np.random.default_rng(seed)
    b = SceneBuilder(name, seed)
    b.rectangle((0, 0, 0), (12.0, 12.0), sample_material("concrete", rng), "floor", name="floor")
    support = _choice(cfg["support"]["weights"], rng)
    top_z, pack_l, pack_w = {"conveyor": _build_conveyor, "tote": _build_tote, "pallet": _build_pallet}[support](
        b, cfg, rng)
    _floor_extras(b, rng)
    n_placed = _add_packages(b, cfg, rng, support, top_z, pack_l, pack_w, assets.library(cfg, name, "package"))
    _camera_and_tof(b, cfg, rng, top_z)
    _lights(b, cfg, rng, top_z)
    params = dict(cfg)
    params["derived"] = {"support": support, "packages_placed": n_placed}
    return b.build(params, max_shapes(cfg))
