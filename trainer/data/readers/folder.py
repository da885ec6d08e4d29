"""A user's own RGB-D captures: one folder, one documented format (README "Bring your own data").

    PATH/rgb/NAME.{png,jpg,jpeg}       colour image (8- or 16-bit; stored as 8-bit sRGB)
    PATH/raw/NAME.{npy,png,exr}        the sensor's raw depth, 0 (or NaN/inf, see below) = no measurement
    PATH/gt/NAME.{npy,png,exr}         optional dense ground truth, in the RGB camera at RGB resolution
    PATH/intrinsics.json

intrinsics.json (every key but K optional):
    {
      "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],    or "K": {"fx": .., "fy": .., "cx": .., "cy": ..}
      "frames": {"NAME": {"K": ..., "raw_camera": ...}},   per-frame overrides
      "depth_scale": 1000,          raw units per metre of PNG depth (required when a PNG is used)
      "gt_depth_scale": 1000,       the same for gt/ PNGs (default: depth_scale)
      "nonfinite_as_missing": false,   NaN / inf in raw or gt mean "no measurement" (else an error)
      "raw_distance": false,        raw holds the distance to the camera centre (many ToF SDKs' radial
      "gt_distance": false,         depth), not planar z: converted with that camera's K
      "raw_camera": {"K": ..., "T_rgb_raw": [[4x4]]}   raw depth from another camera (below)
    }
K follows OpenCV's convention (pixel (0, 0)'s centre at (0, 0)), as calibration tools, ROS
camera_info and the RealSense SDK write it; this project's pixel-centre convention adds 0.5.
.npy and .exr depth are metres; .npy may be (H, W), (1, H, W) or (1, 1, H, W).

Raw depth from another camera (a ToF or LiDAR beside the RGB camera, another resolution): with
`raw_camera`, every raw pixel is back-projected with the raw camera's K (planar z along its axis),
moved into the RGB camera by T_rgb_raw (4x4, raw frame -> RGB frame, metres, OpenCV axes) and
splatted with the nearest-point z-buffer of `sensors.geometry.zbuffer_splat`, as the simulated ToF
is. Without `raw_camera`, raw must already be registered to the RGB image (same H x W).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import NATIVE, Item, ReaderDataset, check_shapes, clean_depth, distance_to_planar
from trainer.data.sample import Sample

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".npy", ".png", ".exr")
META = "intrinsics.json"


def parse_K(v, where: str) -> np.ndarray:
    """A 3x3 list or {fx, fy, cx, cy} in OpenCV convention -> K in this project's convention (+0.5)."""
    try:
        if isinstance(v, dict):
            K = np.array([[v["fx"], 0.0, v["cx"]], [0.0, v["fy"], v["cy"]], [0.0, 0.0, 1.0]], np.float64)
        else:
            K = np.asarray(v, np.float64).reshape(3, 3)
    except (KeyError, TypeError, ValueError):
        raise DataError(f"{where}: K must be a 3x3 list or {{fx, fy, cx, cy}}, got {v!r}") from None
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise DataError(f"{where}: K must be finite with fx, fy > 0 and last row [0, 0, 1], got {K.tolist()}")
    K = K.copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


def parse_T(v, where: str) -> np.ndarray:
    try:
        T = np.asarray(v, np.float64).reshape(4, 4)
    except (TypeError, ValueError):
        raise DataError(f"{where}: T_rgb_raw must be a 4x4 list, got {v!r}") from None
    R = T[:3, :3]
    rigid = np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(R @ R.T, np.eye(3), atol=1e-4)
    if not np.isfinite(T).all() or not rigid:
        raise DataError(f"{where}: T_rgb_raw must be a rigid 4x4 transform (orthonormal rotation, last row 0 0 0 1)")
    return T


def reproject(raw: np.ndarray, K_raw: np.ndarray, T_rgb_raw: np.ndarray, K_rgb: np.ndarray,
              width: int, height: int) -> np.ndarray:
    """Raw planar depth in its own camera -> planar depth in the RGB camera (nearest point per pixel)."""
    from scenes.frame import pixel_rays
    from sensors import geometry

    h, w = raw.shape
    idx = np.flatnonzero(raw > 0)
    rays = pixel_rays(K_raw, w, h).reshape(-1, 3)[idx]
    pts = rays * raw.reshape(-1)[idx, None].astype(np.float64)
    pts_rgb = geometry.transform(T_rgb_raw, pts)
    depth, _, _ = geometry.zbuffer_splat(pts_rgb, K_rgb, width, height)
    return depth


def _one(folder: Path, stem: str, suffixes) -> Path | None:
    hits = [folder / f"{stem}{s}" for s in suffixes if (folder / f"{stem}{s}").is_file()]
    if len(hits) > 1:
        raise DataError(f"{folder}: two files for frame {stem!r}: {hits[0].name}, {hits[1].name}")
    return hits[0] if hits else None


class CaptureFolder(ReaderDataset):
    kind = "folder"
    layout = "rgb/NAME.{png,jpg} + raw/NAME.{npy,png,exr} [+ gt/NAME.*] + intrinsics.json"
    splits = ("all", "test")
    eval_patterns = ("native", "holes", "range_20_80", "random_500")
    pattern_labels = {"native": "Native (raw/)"}
    ships_native = True

    def __init__(self, root, split="all", val_fraction=0.0, name=""):
        self.meta: dict = {}
        super().__init__(root, split, val_fraction, name or Path(root).name)
        self.has_gt = all("gt" in it.files for it in self.items) and bool(self.items)

    def default_patterns(self) -> list[str]:
        return list(self.eval_patterns) if self.has_gt else ["native"]

    def scan(self, split):
        meta_path = self.root / META
        if not meta_path.is_file():
            raise DataError(f"{meta_path}: missing (a capture folder needs {self.layout})")
        try:
            self.meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise DataError(f"{meta_path}: not valid JSON: {e}") from None
        if not isinstance(self.meta, dict):
            raise DataError(f"{meta_path}: must be a JSON object")
        known = {"K", "frames", "depth_scale", "gt_depth_scale", "nonfinite_as_missing", "raw_camera",
                 "raw_distance", "gt_distance"}
        extra = sorted(set(self.meta) - known)
        if extra:
            raise DataError(f"{meta_path}: unknown key {extra[0]!r} (valid: {', '.join(sorted(known))})")
        rgb_dir, raw_dir, gt_dir = self.root / "rgb", self.root / "raw", self.root / "gt"
        for d in (rgb_dir, raw_dir):
            if not d.is_dir():
                raise DataError(f"{d}: missing folder (a capture folder needs {self.layout})")
        frames = self.meta.get("frames", {})
        if not isinstance(frames, dict):
            raise DataError(f"{meta_path}: 'frames' must map frame names to {{K, raw_camera}}")
        items, missing = [], []
        stems = sorted({p.stem for p in rgb_dir.iterdir() if p.suffix.lower() in RGB_SUFFIXES})
        if not stems:
            raise DataError(f"{rgb_dir}: no NAME.{{png,jpg,jpeg}} images")
        for stem in stems:
            rgb = _one(rgb_dir, stem, RGB_SUFFIXES + tuple(s.upper() for s in RGB_SUFFIXES))
            raw = _one(raw_dir, stem, DEPTH_SUFFIXES)
            if raw is None:
                missing.append(raw_dir / f"{stem}.{{npy,png,exr}}")
                continue
            files = {"rgb": rgb, "raw": raw}
            if gt_dir.is_dir():
                gt = _one(gt_dir, stem, DEPTH_SUFFIXES)
                if gt is None:
                    missing.append(gt_dir / f"{stem}.{{npy,png,exr}}")
                    continue
                files["gt"] = gt
            fm = frames.get(stem, {})
            if "K" not in fm and "K" not in self.meta:
                raise DataError(f"{meta_path}: no K for frame {stem!r} (give a top-level K or frames.{stem}.K)")
            items.append(Item(f"folder/{self.root.name}/{stem}", files, {"frame": fm}))
        if missing:
            raise DataError(f"{missing[0]}: missing ({len(missing)} frame(s) of {rgb_dir} have no matching "
                            f"file; expected {self.layout})")
        unknown = sorted(set(frames) - set(stems))
        if unknown:
            raise DataError(f"{meta_path}: frames.{unknown[0]} names no image in {rgb_dir}")
        return items

    def _depth(self, path: Path, scale_key: str) -> np.ndarray:
        from trainer.data.depth_io import DepthFileError, read_depth

        scale = None
        if path.suffix.lower() == ".png":
            scale = self.meta.get(scale_key, self.meta.get("depth_scale"))
            if scale is None:
                raise DataError(f"{path}: PNG depth needs 'depth_scale' (units per metre) in {self.root / META}")
        try:
            return read_depth(path, scale, bool(self.meta.get("nonfinite_as_missing", False)))
        except DepthFileError as e:
            raise DataError(str(e)) from None

    def load(self, it: Item) -> Sample:
        from trainer.data.depth_io import DepthFileError, read_rgb

        where = f"{self.root / META}"
        fm = it.meta["frame"]
        try:
            rgb = np.round(read_rgb(it.files["rgb"]) * 255.0).astype(np.uint8)
        except DepthFileError as e:
            raise DataError(str(e)) from None
        h, w = rgb.shape[:2]
        K = parse_K(fm.get("K", self.meta.get("K")), where)
        raw = self._depth(it.files["raw"], "depth_scale")
        cam = fm.get("raw_camera", self.meta.get("raw_camera"))
        if cam is not None:
            if not isinstance(cam, dict) or "K" not in cam:
                raise DataError(f"{where}: raw_camera needs K (and T_rgb_raw, default identity)")
            T = parse_T(cam.get("T_rgb_raw", np.eye(4).tolist()), where)
            K_raw = parse_K(cam["K"], where + ": raw_camera")
            if self.meta.get("raw_distance"):
                raw = distance_to_planar(raw, K_raw)
            raw = reproject(raw, K_raw, T, K, w, h)
        elif self.meta.get("raw_distance") and raw.shape == (h, w):
            raw = distance_to_planar(raw, K)
        elif raw.shape != (h, w):
            raise DataError(f"{it.files['raw']}: raw depth is {raw.shape[1]}x{raw.shape[0]} but "
                            f"{it.files['rgb'].name} is {w}x{h}; register it or give raw_camera in {META}")
        depth = np.zeros((h, w), np.float32)
        if "gt" in it.files:
            depth = self._depth(it.files["gt"], "gt_depth_scale")
            check_shapes(it.files["gt"], rgb, gt=depth)
            if self.meta.get("gt_distance"):
                depth = distance_to_planar(depth, K)
        return Sample(key=it.key, rgb=rgb, depth=clean_depth(depth), K=K, raw={NATIVE: clean_depth(raw)})
