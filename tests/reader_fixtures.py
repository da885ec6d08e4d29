"""Fixture writers for the dataset readers: tiny trees in each dataset's exact published layout.

Every writer puts real file names, dtypes and encodings on disk (uint16 PNGs with the dataset's
scale, HDF5 / .mat / .npy / raw float32 files) and returns what it wrote, in metres, so tests can
compare decoded values with the truth. Depth maps are smooth ramps with a few holes and a few values
outside each benchmark's valid range (to test the range rules).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


def ramp(h: int, w: int, lo: float, hi: float, seed: int = 0, holes: float = 0.1) -> np.ndarray:
    """float32 (h, w) depth rising from lo (top-left) to hi (bottom-right), `holes` fraction zeroed."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    d = lo + (hi - lo) * (0.5 * y / max(h - 1, 1) + 0.5 * x / max(w - 1, 1))
    d[rng.random((h, w)) < holes] = 0.0
    return d.astype(np.float32)


def rgb_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed + 100).integers(0, 256, (h, w, 3), dtype=np.uint8)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def write_png16(path: Path, metres: np.ndarray, scale: float) -> np.ndarray:
    """Write round(metres * scale) as uint16; return the metres a reader must decode."""
    path.parent.mkdir(parents=True, exist_ok=True)
    v = np.clip(np.round(metres * scale), 0, 65535).astype(np.uint16)
    assert cv2.imwrite(str(path), v)
    return v.astype(np.float32) / np.float32(scale)


# -- KITTI DC val_selection_cropped -------------------------------------------------------------------
KITTI_FRAMES = (("2011_09_26_drive_0002", 5, 2), ("2011_09_26_drive_0002", 6, 3))


def write_kitti_dc(root: Path, h: int = 352, w: int = 1216) -> dict:
    d = root / "depth_selection" / "val_selection_cropped"
    out = {}
    for i, (drive, frame, cam) in enumerate(KITTI_FRAMES):
        stem = f"{drive}_sync_{{}}_{frame:010d}_image_0{cam}"
        gt = ramp(h, w, 2.0, 120.0, seed=i, holes=0.6)  # top of the ramp beyond the 100 m cap
        vel = ramp(h, w, 3.0, 80.0, seed=10 + i, holes=0.96)
        rgb = rgb_image(h, w, i)
        write_rgb(d / "image" / (stem.format("image") + ".png"), rgb)
        K = np.array([[721.5377, 0.0, 596.5593], [0.0, 721.5377, 149.854], [0.0, 0.0, 1.0]])
        (d / "intrinsics").mkdir(parents=True, exist_ok=True)
        (d / "intrinsics" / (stem.format("image") + ".txt")).write_text(" ".join(f"{v:.6e}" for v in K.ravel()) + "\n")
        out[(drive, frame, cam)] = {
            "rgb": rgb, "K": K,
            "gt": write_png16(d / "groundtruth_depth" / (stem.format("groundtruth_depth") + ".png"), gt, 256.0),
            "velodyne": write_png16(d / "velodyne_raw" / (stem.format("velodyne_raw") + ".png"), vel, 256.0),
        }
    return {"path": d, "frames": out}


# -- NYUv2 depth-completion h5 --------------------------------------------------------------------------
def write_nyu_h5(root: Path, n_test: int = 2, n_train: int = 1) -> dict:
    import h5py

    base = root / "nyudepthv2"
    out = {}
    files = [base / "val" / "official" / f"{i + 1:05d}.h5" for i in range(n_test)]
    files += [base / "train" / "kitchen_0004" / f"{i + 1:05d}.h5" for i in range(n_train)]
    for i, f in enumerate(files):
        f.parent.mkdir(parents=True, exist_ok=True)
        depth = ramp(480, 640, 0.5, 12.0, seed=i, holes=0.0)  # far corner beyond the 10 m cap
        rgb = rgb_image(480, 640, i)
        with h5py.File(f, "w") as h:
            h.create_dataset("rgb", data=rgb.transpose(2, 0, 1))
            h.create_dataset("depth", data=depth)
        out[f] = {"rgb": rgb, "depth": depth}
    return {"path": base, "frames": out}


# -- iBims-1 ----------------------------------------------------------------------------------------------
def write_ibims(root: Path, names=("corridor_01", "kitchen_02")) -> dict:
    import scipy.io

    base = root / "iBims-1"
    (base / "ibims1_core_mat").mkdir(parents=True, exist_ok=True)
    (base / "imagelist.txt").write_text("\n".join(names) + "\n")
    out = {}
    for i, n in enumerate(names):
        depth = ramp(480, 640, 1.0, 60.0, seed=i, holes=0.05)  # beyond 50 m at the far corner
        mask_invalid = np.ones((480, 640), np.uint8)
        mask_invalid[:20] = 0
        mask_transp = np.ones((480, 640), np.uint8)
        mask_transp[:, :30] = 0
        calib = np.array([[559.62, 0, 0], [0, 558.14, 0], [361.87, 241.95, 1]])  # stored transposed
        rgb = rgb_image(480, 640, i)
        data = {"rgb": rgb, "depth": depth.astype(np.float64), "calib": calib, "mask_invalid": mask_invalid,
                "mask_transp": mask_transp, "edges": np.zeros((480, 640), np.uint8)}
        scipy.io.savemat(base / "ibims1_core_mat" / f"{n}.mat", {"data": data})
        out[n] = {**data, "depth": depth}
    return {"path": base, "frames": out}


# -- VOID ------------------------------------------------------------------------------------------------
def write_void(root: Path, density: int = 150, seqs=("classroom0", "office1")) -> dict:
    base = root / "void_release" / f"void_{density}"
    out, lines = {}, {"image": [], "sparse_depth": []}
    K = np.array([[514.638, 0.0, 315.267], [0.0, 518.858, 247.358], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    for i, seq in enumerate(seqs):
        s = base / "data" / seq
        (s / "image").mkdir(parents=True, exist_ok=True)
        np.savetxt(s / "K.txt", K)
        ts = f"{1552098057 + i}.{8059 + i:04d}"
        gt = ramp(480, 640, 0.1, 6.0, seed=i, holes=0.1)  # both ends outside [0.2, 5.0]
        sparse = np.zeros((480, 640), np.float32)
        idx = rng.choice(480 * 640, density, replace=False)
        sparse.ravel()[idx] = rng.uniform(0.5, 3.0, density)
        validity = (sparse > 0).astype(np.uint16) * 256
        stray = rng.choice(np.flatnonzero(sparse == 0), 3, replace=False)
        sparse.ravel()[stray] = 1.5  # values the validity map does not mark: the reader drops them
        rgb = rgb_image(480, 640, i)
        write_rgb(s / "image" / f"{ts}.png", rgb)
        out[(seq, ts)] = {
            "rgb": rgb, "K": K,
            "gt": write_png16(s / "ground_truth" / f"{ts}.png", gt, 256.0),
            "sparse": write_png16(s / "sparse_depth" / f"{ts}.png", sparse, 256.0) * (validity > 0),
        }
        (s / "validity_map").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(s / "validity_map" / f"{ts}.png"), validity)
        lines["image"].append(f"void_{density}/data/{seq}/image/{ts}.png")
        lines["sparse_depth"].append(f"void_{density}/data/{seq}/sparse_depth/{ts}.png")
    for kind, ls in lines.items():
        (base / f"test_{kind}.txt").write_text("\n".join(ls) + "\n")
    (base / "train_image.txt").write_text("")
    return {"path": base, "frames": out}


# -- DIODE -----------------------------------------------------------------------------------------------
def write_diode(root: Path) -> dict:
    base = root / "diode"
    out = {}
    for i, (domain, scene, scan) in enumerate((("indoors", 21, 189), ("outdoor", 22, 196))):
        d = base / "val" / domain / f"scene_{scene:05d}" / f"scan_{scan:05d}"
        d.mkdir(parents=True, exist_ok=True)
        stem = f"{scene:05d}_{scan:05d}_{domain}_{200 + 150 * i}_010"
        depth = ramp(768, 1024, 0.05, 30.0, seed=i, holes=0.0)  # starts below the 0.1 m floor
        mask = np.ones((768, 1024), np.float32)
        mask[400:420, 500:560] = 0
        depth[300:310, 100:110] = depth[300, 100] * 3.0  # a step edge the 3x3 filter removes
        rgb = rgb_image(768, 1024, i)
        write_rgb(d / f"{stem}.png", rgb)
        np.save(d / f"{stem}_depth.npy", depth[..., None])
        np.save(d / f"{stem}_depth_mask.npy", mask)
        out[(domain, stem)] = {"rgb": rgb, "depth": depth, "mask": mask}
    return {"path": base, "frames": out}


# -- ETH3D (Marigold / OMNI-DC packing) -------------------------------------------------------------------
def write_eth3d(root: Path, scenes=(("pipes", "DSC_0634"), ("office", "DSC_0219")), sparse: bool = True,
                calib: bool = True) -> dict:
    base = root / "eth3d"
    out = {}
    h, w = 4032, 6048
    for i, (scene, stem) in enumerate(scenes):
        img = base / "rgb" / scene / "images" / "dslr_images" / f"{stem}.JPG"
        rgb = np.zeros((h, w, 3), np.uint8)
        rgb[..., i % 3] = 128
        write_rgb(img, rgb)
        depth = np.full((h, w), np.inf, np.float32)
        depth[::3, ::2] = 2.0 + i  # ~1/6 of the pixels carry GT, as the sparse laser GT does
        depth[1000:1008, 1000:1008] = np.inf
        gt = base / "depth" / f"{scene}_dslr_depth" / scene / "ground_truth_depth" / "dslr_images" / f"{stem}.JPG"
        gt.parent.mkdir(parents=True, exist_ok=True)
        depth.astype("<f4").tofile(gt)
        entry = {"depth": depth}
        if sparse:
            sp = np.zeros((480, 640), np.float32)
            sp[100, 200], sp[300, 400] = 2.5, 3.5
            (base / "sparse_depth" / scene).mkdir(parents=True, exist_ok=True)
            np.save(base / "sparse_depth" / scene / f"{stem}.npy", sp)
            entry["sparse"] = sp
        if calib:
            c = base / "rgb" / scene / "dslr_calibration_jpg"
            c.mkdir(parents=True, exist_ok=True)
            (c / "cameras.txt").write_text("# Camera list\n0 THIN_PRISM_FISHEYE 6048 4032 3408.0 3409.0 3117.0 2064.0 "
                                           "0 0 0 0 0 0 0 0\n")
            (c / "images.txt").write_text(f"# Image list\n1 1 0 0 0 0 0 0 0 dslr_images/{stem}.JPG\n\n")
        out[(scene, stem)] = entry
    return {"path": base, "frames": out}


# -- Virtual KITTI 2 ---------------------------------------------------------------------------------------
def write_vkitti2(root: Path, h: int = 375, w: int = 1242, frames: int = 2) -> dict:
    out = {}
    for var in ("clone", "fog"):
        tg = root / "vkitti_2.0.3_textgt" / "Scene01" / var
        tg.mkdir(parents=True, exist_ok=True)
        lines = ["frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]"]
        for f in range(frames):
            for cam in (0, 1):
                lines.append(f"{f} {cam} 725.0087 725.0087 620.5 187")
                rgb = rgb_image(h, w, f + 10 * cam)
                write_rgb(root / "vkitti_2.0.3_rgb" / "Scene01" / var / "frames" / "rgb" / f"Camera_{cam}"
                          / f"rgb_{f:05d}.jpg", rgb)
                d = ramp(h, w, 3.0, 120.0, seed=f + cam, holes=0.0)
                d[:40] = 655.35  # sky: saturated at 65535
                dec = write_png16(root / "vkitti_2.0.3_depth" / "Scene01" / var / "frames" / "depth" / f"Camera_{cam}"
                                  / f"depth_{f:05d}.png", d, 100.0)
                out[(var, cam, f)] = {"depth": dec}
        (tg / "intrinsic.txt").write_text("\n".join(lines) + "\n")
    return {"path": root, "frames": out}


# -- TartanAir ---------------------------------------------------------------------------------------------
def write_tartanair(root: Path, frames: int = 2, dtype=np.float32) -> dict:
    out = {}
    for env, diff in (("abandonedfactory", "Easy"), ("office", "Hard")):
        t = root / env / diff / "P000"
        for f in range(frames):
            rgb = rgb_image(480, 640, f)
            write_rgb(t / "image_left" / f"{f:06d}_left.png", rgb)
            d = ramp(480, 640, 1.0, 90.0, seed=f, holes=0.0)
            d[:30] = 10000.0  # sky: large finite value
            (t / "depth_left").mkdir(parents=True, exist_ok=True)
            np.save(t / "depth_left" / f"{f:06d}_left_depth.npy", d.astype(dtype))
            out[(env, diff, f)] = {"depth": d.astype(dtype).astype(np.float32), "rgb": rgb}
        (t / "pose_left.txt").write_text("0 0 0 0 0 0 1\n" * frames)
    return {"path": root, "frames": out}


# -- a user's capture folder ---------------------------------------------------------------------------------
def write_capture(root: Path, n: int = 3, h: int = 48, w: int = 64, gt: bool = True, png: bool = True) -> dict:
    """rgb/, raw/ (registered, 16-bit mm PNG or .npy), gt/ (.npy metres), intrinsics.json."""
    root.mkdir(parents=True, exist_ok=True)
    out = {}
    K = [[0.8 * w, 0.0, w / 2 - 0.5], [0.0, 0.8 * w, h / 2 - 0.5], [0.0, 0.0, 1.0]]
    for i in range(n):
        name = f"frame_{i:03d}"
        rng = np.random.default_rng(i)
        y = np.arange(h, dtype=np.float32)[:, None] + 0.5
        depth = np.repeat(4.0 / (1.0 + 0.6 * y / h), w, axis=1).astype(np.float32)
        depth[h // 3:h // 2, w // 4:w // 2] = 1.5
        shade = np.clip(2.0 / depth, 0.2, 1.0)[..., None]
        rgb = (np.clip(0.7 * shade + rng.normal(0, 0.03, (h, w, 3)), 0, 1) * 255).astype(np.uint8)
        write_rgb(root / "rgb" / f"{name}.png", rgb)
        raw = np.where(rng.random((h, w)) < 0.3, depth, 0.0).astype(np.float32)
        (root / "raw").mkdir(exist_ok=True)
        if png:
            raw = write_png16(root / "raw" / f"{name}.png", raw, 1000.0)
        else:
            np.save(root / "raw" / f"{name}.npy", raw)
        if gt:
            (root / "gt").mkdir(exist_ok=True)
            np.save(root / "gt" / f"{name}.npy", depth)
        out[name] = {"rgb": rgb, "raw": raw, "gt": depth}
    (root / "intrinsics.json").write_text(json.dumps({"K": K, "depth_scale": 1000}))
    return {"path": root, "frames": out, "K": np.asarray(K)}
