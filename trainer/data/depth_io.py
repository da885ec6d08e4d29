"""Reading RGB and raw depth files, writing depth / point clouds, for `trainer predict`.

Depth formats (result: float32 (H, W) planar depth in metres, 0 = no measurement):
- `.npy`: (H, W), (1, H, W) or (1, 1, H, W) (the release's / `real_samples` layout), metres unless a
  `depth_scale` is given (then raw / scale). Loaded with allow_pickle=False.
- `.png`: single-channel 8/16-bit integers, raw / `depth_scale` (required: e.g. 1000 for millimetres,
  256 for KITTI, 5000 for TUM). 0 stays "no measurement".
- `.exr`: OpenEXR 3.x; the channel `Z`, `depth`, `Y` or `R` (first present), or the only channel.
NaN / inf / negative values are rejected with an error naming the file, unless `nonfinite_as_missing`
(then NaN / inf become 0, the usual "no return" encoding of some sensors' EXR output).

Point clouds: binary little-endian PLY (x, y, z float32 in the camera frame, OpenCV axes; optional uchar
RGB), back-projected with the project's pixel-centre convention (`scenes.frame.pixel_rays`: pixel (c, r)
has its centre at (c + 0.5, r + 0.5)). All writes are atomic (temporary name, then rename).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from scenes.atomic import atomic_path, atomic_write_bytes

DEPTH_SUFFIXES = (".npy", ".png", ".exr")
EXR_CHANNELS = ("Z", "depth", "Y", "R")


class DepthFileError(ValueError):
    """A depth / image file that cannot be used; the message names the file and the problem."""


def read_rgb(path) -> np.ndarray:
    """8/16-bit RGB(A) or grayscale image -> (H, W, 3) float32 in [0, 1] (RGB order)."""
    path = Path(path)
    if not path.is_file():
        raise DepthFileError(f"{path}: RGB image not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DepthFileError(f"{path}: not a readable image")
    scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(img.dtype)
    if scale is None:
        raise DepthFileError(f"{path}: unsupported image dtype {img.dtype} (need 8- or 16-bit)")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    elif img.shape[-1] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[-1] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DepthFileError(f"{path}: unsupported channel count {img.shape[-1]}")
    return (img.astype(np.float32) / scale).clip(0.0, 1.0)


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    try:
        channels = OpenEXR.File(str(path), separate_channels=True).channels()
    except Exception as e:
        raise DepthFileError(f"{path}: not a readable OpenEXR file ({e})") from e
    name = next((c for c in EXR_CHANNELS if c in channels), None)
    if name is None:
        if len(channels) != 1:
            raise DepthFileError(f"{path}: no depth channel among {sorted(channels)} (looked for {EXR_CHANNELS})")
        name = next(iter(channels))
    return np.asarray(channels[name].pixels)


def read_depth(path, depth_scale: float | None = None, nonfinite_as_missing: bool = False) -> np.ndarray:
    """Raw depth file -> float32 (H, W) metres, 0 = missing (see module docstring for the formats)."""
    path = Path(path)
    if not path.is_file():
        raise DepthFileError(f"{path}: depth file not found")
    if depth_scale is not None and not (np.isfinite(depth_scale) and depth_scale > 0):
        raise DepthFileError(f"{path}: depth scale must be a positive number, got {depth_scale}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except Exception as e:
            raise DepthFileError(f"{path}: not a readable .npy array ({e})") from e
    elif suffix == ".png":
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DepthFileError(f"{path}: not a readable PNG")
        if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
            raise DepthFileError(f"{path}: depth PNG must be single-channel 8/16-bit, got {raw.dtype} "
                                 f"with shape {raw.shape}")
        if depth_scale is None:
            raise DepthFileError(f"{path}: a PNG depth needs --depth-scale (raw units per metre, e.g. 1000 for mm, "
                                 f"256 for KITTI)")
    elif suffix == ".exr":
        raw = _read_exr(path)
    else:
        raise DepthFileError(f"{path}: unsupported depth format {suffix!r} (use {', '.join(DEPTH_SUFFIXES)})")
    if not np.issubdtype(raw.dtype, np.number) or np.issubdtype(raw.dtype, np.complexfloating):
        raise DepthFileError(f"{path}: depth must be numeric, got dtype {raw.dtype}")
    while raw.ndim > 2 and raw.shape[0] == 1:
        raw = raw[0]
    if raw.ndim != 2:
        raise DepthFileError(f"{path}: depth must be (H, W) or (1, 1, H, W), got shape {raw.shape}")
    depth = raw.astype(np.float32)
    if depth_scale is not None:
        depth = depth / np.float32(depth_scale)
    finite = np.isfinite(depth)
    if not finite.all():
        if not nonfinite_as_missing:
            raise DepthFileError(f"{path}: {int((~finite).sum())} NaN/inf depth values (0 means 'no measurement'; "
                                 f"pass --nonfinite-as-missing to treat them as missing)")
        depth = np.where(finite, depth, 0.0).astype(np.float32)
    if (depth < 0).any():
        raise DepthFileError(f"{path}: negative depth values (min {float(depth.min()):.4g})")
    return depth


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """'fx,fy,cx,cy' in pixels -> floats (fx, fy > 0)."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError as e:
        raise DepthFileError(f"--intrinsics must be 'fx,fy,cx,cy' numbers, got {text!r}") from e
    if len(vals) != 4 or not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise DepthFileError(f"--intrinsics must be 'fx,fy,cx,cy' with fx, fy > 0, got {text!r}")
    return vals  # type: ignore[return-value]


def backproject(depth: np.ndarray, intrinsics: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Valid pixels of a planar depth map -> (N, 3) float32 camera-frame points and their (N,) flat indices."""
    from scenes.frame import pixel_rays

    fx, fy, cx, cy = intrinsics
    h, w = depth.shape
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    rays = pixel_rays(K, w, h)  # (H, W, 3), z = 1
    idx = np.flatnonzero((depth > 0) & np.isfinite(depth))
    pts = rays.reshape(-1, 3)[idx] * depth.reshape(-1)[idx, None]
    return pts.astype(np.float32), idx


def write_ply(path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Binary little-endian PLY with float x, y, z (+ uchar red, green, blue). Atomic."""
    path = Path(path)
    pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(pts)}",
              "property float x", "property float y", "property float z"]
    if colors is not None:
        col = np.asarray(colors).reshape(-1, 3)
        if len(col) != len(pts):
            raise ValueError(f"write_ply: {len(pts)} points but {len(col)} colours")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    rec = np.empty(len(pts), dtype=fields)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colors is not None:
        rec["red"], rec["green"], rec["blue"] = col[:, 0], col[:, 1], col[:, 2]
    atomic_write_bytes(path, ("\n".join(header + ["end_header"]) + "\n").encode("ascii") + rec.tobytes())
    return path


def read_ply(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read back a PLY written by `write_ply` -> (points (N, 3), colours (N, 3) or None)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n = int(next(line.split()[-1] for line in header if line.startswith("element vertex")))
    has_col = any("red" in line for line in header)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("red", "u1"), ("green", "u1"), ("blue", "u1")]
                                                          if has_col else [])
    rec = np.frombuffer(data[end:], dtype=fields, count=n)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    col = np.stack([rec["red"], rec["green"], rec["blue"]], axis=1) if has_col else None
    return pts, col


def write_npy(path, array: np.ndarray) -> Path:
    """np.save atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        np.save(tmp, array)
    return path
