"""`HypersimDataset`: a Hypersim-layout tree (apple/ml-hypersim) as a trainer data source.

Layout (one folder per scene, every HDF5 array under the key "dataset"):
    <root>/ai_VVV_NNN/images/scene_cam_XX_final_hdf5/frame.IIII.color.hdf5          HDR radiance
    <root>/ai_VVV_NNN/images/scene_cam_XX_geometry_hdf5/frame.IIII.depth_meters.hdf5 distance (m)
    ... frame.IIII.render_entity_id.hdf5 (-1 = no surface), .semantic.hdf5, .semantic_instance.hdf5
    <root>/metadata_images_split_scene_v1.csv        optional split (scene_name, camera_name,
                                                     frame_id, included_in_public_release, ...,
                                                     split_partition_name)
    <root>/metadata_camera_parameters.csv            optional per-scene M_cam_from_uv_00..22

Physical model (see docs/datasets.md §2):
- `depth_meters` is the Euclidean distance to the optical centre. Planar depth along the optical
  axis is z = dist * |r_z| / ||r|| for the pixel-centre ray r. Without per-scene metadata the ray
  is (x, y, f) on the pixel-centre grid with f = (W/2) / tan(pi/6) (horizontal FOV pi/3; 886.81 px
  at W = 1024). With metadata, r = M_cam_from_uv [u, v, 1]^T with pixel-centre NDC u, v in [-1, 1]
  (v = +1 on the top row), which also covers tilt-shift cameras.
- Colour is tone-mapped like Hypersim's `scene_generate_images_tonemap.py`: over valid pixels
  (render_entity_id != -1) brightness = 0.3 R + 0.59 G + 0.11 B, scale = 0.8^2.2 / p90(brightness)
  (0 if p90 < 1e-4), rgb = clip(max(scale * color, 0)^(1/2.2), 0, 1).
- Invalid, non-finite and non-positive depth (and pixels without a surface) become 0.
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np

from trainer.data.errors import DataError
from trainer.data.order import StreamOrder
from trainer.data.sample import Sample
from trainer.data.shards import is_validation

SPLIT_CSV = "metadata_images_split_scene_v1.csv"
CAMERA_CSV = "metadata_camera_parameters.csv"
HFOV = math.pi / 3  # Hypersim's default horizontal field of view (ml-hypersim issue #75)
_COLOR_RE = re.compile(r"^frame\.(\d+)\.color\.hdf5$")
_CAM_RE = re.compile(r"^scene_(cam_\d+)_final_hdf5$")

# tone-mapping constants of Hypersim's scene_generate_images_tonemap.py
_GAMMA = 1.0 / 2.2
_P = 90
_TARGET = 0.8


def tonemap(color: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """HDR radiance (H, W, 3) -> uint8 sRGB-like image with Hypersim's percentile exposure."""
    c = np.nan_to_num(np.asarray(color, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    valid = np.ones(c.shape[:2], bool) if valid is None else valid
    brightness = 0.3 * c[..., 0] + 0.59 * c[..., 1] + 0.11 * c[..., 2]
    if not valid.any():
        scale = 1.0
    else:
        p = float(np.percentile(brightness[valid], _P))
        scale = 0.0 if p < 1e-4 else _TARGET ** (1.0 / _GAMMA) / p
    rgb = np.clip(np.power(np.maximum(scale * c, 0.0), _GAMMA), 0.0, 1.0)
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def _ndc_rays(M: np.ndarray | None, width: int, height: int) -> np.ndarray:
    """Pixel-centre rays (H, W, 3) in Hypersim's camera frame (+x right, +y up, +z backwards)."""
    if M is None:
        f = (width / 2.0) / math.tan(HFOV / 2.0)
        x = np.arange(width, dtype=np.float64) - width / 2.0 + 0.5
        y = height / 2.0 - 0.5 - np.arange(height, dtype=np.float64)
        xx, yy = np.meshgrid(x, y)
        return np.stack([xx, yy, -np.full_like(xx, f)], axis=-1)
    u = (np.arange(width, dtype=np.float64) + 0.5) / width * 2.0 - 1.0
    v = 1.0 - (np.arange(height, dtype=np.float64) + 0.5) / height * 2.0
    uu, vv = np.meshgrid(u, v)
    uv1 = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
    return uv1 @ np.asarray(M, np.float64).T


def planar_factor(M: np.ndarray | None, width: int, height: int) -> np.ndarray:
    """(H, W) float32 factor with planar depth = distance * factor (= |r_z| / ||r||)."""
    r = _ndc_rays(M, width, height)
    return (np.abs(r[..., 2]) / np.linalg.norm(r, axis=-1)).astype(np.float32)


def intrinsics(M: np.ndarray | None, width: int, height: int) -> np.ndarray:
    """OpenCV K (pixel-centre convention) fitted to the camera's rays; exact for non-tilt-shift cameras."""
    r = _ndc_rays(M, width, height).reshape(-1, 3)
    # OpenCV frame: x right, y down, z forward = Hypersim (x, -y, -z)
    x, y = r[:, 0] / -r[:, 2], -r[:, 1] / -r[:, 2]
    cols = np.tile(np.arange(width) + 0.5, height)
    rows = np.repeat(np.arange(height) + 0.5, width)
    A = np.stack([x, y, np.ones_like(x)], axis=1)
    (fx, s, cx), *_ = np.linalg.lstsq(A, cols, rcond=None)
    (_, fy, cy), *_ = np.linalg.lstsq(A, rows, rcond=None)
    return np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _read_h5(path: Path) -> np.ndarray:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            if "dataset" not in f:
                raise DataError(f"{path}: no 'dataset' array (Hypersim stores every array under that key)")
            return f["dataset"][()]
    except OSError as e:
        raise DataError(f"{path}: not a readable HDF5 file: {e}") from None


def _truthy(s: str) -> bool:
    return str(s).strip().lower() in ("true", "1", "yes")


class HypersimDataset:
    """Frames of a Hypersim-layout tree.

    split: a `split_partition_name` ("train", "val", "test") when the split CSV exists, or "all".
    Without the CSV, "train"/"val" fall back to the hash split of `is_validation(key, val_fraction)`.
    """

    def __init__(self, root: str | Path, split: str = "train", split_csv: str | Path | None = None,
                 val_fraction: float = 0.0, name: str = ""):
        self.root = Path(root)
        self.name = name or self.root.name
        if not self.root.is_dir():
            raise DataError(f"{self.root}: Hypersim tree not found")
        frames = self._scan()
        if not frames:
            raise DataError(f"{self.root}: no ai_*/images/scene_cam_*_final_hdf5/frame.*.color.hdf5 files")
        csv_path = Path(split_csv) if split_csv else self.root / SPLIT_CSV
        if split_csv and not csv_path.is_file():
            raise DataError(f"{csv_path}: Hypersim split CSV not found")
        if split != "all" and csv_path.is_file():
            wanted = self._read_split(csv_path, split)
            frames = [f for f in frames if (f[0], f[1], f[2]) in wanted]
        elif split in ("train", "val"):
            frames = [f for f in frames if is_validation(self._key(*f[:3]), val_fraction) == (split == "val")]
        elif split != "all":
            raise DataError(f"{self.root}: split {split!r} needs the split CSV {csv_path.name} (or use train/val/all)")
        self.frames = frames
        self.cameras = self._read_cameras(self.root / CAMERA_CSV)
        self._factor_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self.unit_sizes = np.ones(len(self.frames), np.int64)

    @staticmethod
    def _key(scene: str, cam: str, frame: int) -> str:
        return f"hypersim/{scene}/{cam}/{frame:04d}"

    def _scan(self) -> list[tuple[str, str, int, Path, Path]]:
        out = []
        missing_depth = []
        for scene_dir in sorted(p for p in self.root.iterdir() if p.is_dir() and p.name.startswith("ai_")):
            images = scene_dir / "images"
            if not images.is_dir():
                continue
            for final in sorted(images.iterdir()):
                m = _CAM_RE.match(final.name)
                if not m:
                    continue
                cam = m.group(1)
                geom = images / f"scene_{cam}_geometry_hdf5"
                for color in sorted(final.iterdir()):
                    fm = _COLOR_RE.match(color.name)
                    if not fm:
                        continue
                    depth = geom / f"frame.{fm.group(1)}.depth_meters.hdf5"
                    if not depth.is_file():
                        missing_depth.append(depth)
                        continue
                    out.append((scene_dir.name, cam, int(fm.group(1)), color, depth))
        if missing_depth:
            n = len(missing_depth)
            raise DataError(f"{missing_depth[0]}: depth file missing ({n} colour frame(s) without depth_meters.hdf5)")
        return out

    @staticmethod
    def _read_split(path: Path, split: str) -> set[tuple[str, str, int]]:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            need = {"scene_name", "camera_name", "frame_id", "split_partition_name"}
            if not need <= set(reader.fieldnames or []):
                raise DataError(f"{path}: split CSV needs columns {sorted(need)}, has {reader.fieldnames}")
            out = set()
            for row in reader:
                if "included_in_public_release" in row and not _truthy(row["included_in_public_release"]):
                    continue
                if row["split_partition_name"] == split:
                    out.add((row["scene_name"], row["camera_name"], int(row["frame_id"])))
        return out

    @staticmethod
    def _read_cameras(path: Path) -> dict[str, np.ndarray]:
        if not path.is_file():
            return {}
        out = {}
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            cols = [f"M_cam_from_uv_{i}{j}" for i in range(3) for j in range(3)]
            if "scene_name" not in (reader.fieldnames or []) or not set(cols) <= set(reader.fieldnames or []):
                raise DataError(f"{path}: camera CSV needs scene_name and {cols[0]}..{cols[-1]}")
            for row in reader:
                try:
                    out[row["scene_name"]] = np.array([float(row[c]) for c in cols]).reshape(3, 3)
                except ValueError as e:
                    raise DataError(f"{path}: scene {row['scene_name']}: bad M_cam_from_uv value: {e}") from None
        return out

    def __len__(self) -> int:
        return len(self.frames)

    def stream_order(self, seed: int, buffer: int, rank: int = 0, world: int = 1, shuffle: bool = True) -> StreamOrder:
        return StreamOrder(self.unit_sizes, seed, buffer, rank, world, shuffle)

    def _geometry(self, scene: str, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        M = self.cameras.get(scene)
        key = (scene if M is not None else None, width, height)
        if key not in self._factor_cache:
            self._factor_cache[key] = (planar_factor(M, width, height), intrinsics(M, width, height))
        return self._factor_cache[key]

    def __getitem__(self, g: int) -> Sample:
        scene, cam, frame, color_path, depth_path = self.frames[g]
        dist = _read_h5(depth_path).astype(np.float32)
        color = _read_h5(color_path)
        if dist.ndim != 2 or color.shape[:2] != dist.shape or color.ndim != 3 or color.shape[2] != 3:
            raise DataError(f"{color_path}: colour {color.shape} does not match depth {dist.shape}")
        h, w = dist.shape
        geom = depth_path.parent
        stem = f"frame.{frame:04d}"
        eid_path = geom / f"{stem}.render_entity_id.hdf5"
        surface = _read_h5(eid_path) != -1 if eid_path.is_file() else np.ones((h, w), bool)
        factor, K = self._geometry(scene, w, h)
        valid = surface & np.isfinite(dist) & (dist > 0)
        depth = np.where(valid, np.nan_to_num(dist, nan=0.0, posinf=0.0) * factor, 0.0).astype(np.float32)

        def labels(suffix: str) -> np.ndarray | None:
            p = geom / f"{stem}.{suffix}.hdf5"
            if not p.is_file():
                return None
            a = _read_h5(p).astype(np.int32)
            return np.where(a < 0, 0, a).astype(np.int32)  # Hypersim uses -1 for "unlabelled"

        return Sample(
            key=self._key(scene, cam, frame), rgb=tonemap(color, surface), depth=depth, K=K.copy(),
            instance=labels("semantic_instance"), semantic=labels("semantic"), source=self.name,
        )
