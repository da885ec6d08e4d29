"""Spinning multi-beam LiDAR (Velodyne HDL-64E / HDL-32E / VLP-16 and every-k-th-ring subsets).

Geometry: each laser ("ring") has a fixed elevation; the head spins about its z axis and fires at
a fixed azimuth step. Rays are cast from the LiDAR's own origin through `frame.raycaster` (so the
parallax between LiDAR and camera is real), then the returns are projected into camera 0 with a
min z-buffer, which keeps the occlusion "bleed-through" artefacts that real KITTI depth maps have
(background points seen by the LiDAR past a foreground edge the camera sees in front of them).

LiDAR frame (Velodyne): x forward, y left, z up; azimuth is measured from +x towards +y and
elevation up from the xy plane. Pose: `frame.rig["lidar"]` (T_world_lidar in that convention) if
present, else rigidly mounted on camera 0 at `offset_m` (camera frame) with x = camera z,
y = -camera x, z = -camera y. The default offset (0, -0.08, -0.27) m is KITTI's Velodyne 8 cm above
and 27 cm behind the left colour camera (KITTI raw calibration `Tr_velo_to_cam`).

Elevation tables (ring 0 = highest beam, indices top-down; docs/sensors.md §3):
- HDL-64E S2: +2.0 to -24.9 deg in two non-uniform blocks, the upper 32 lasers +2.0 .. -8.53 deg
  (~1/3 deg apart), the lower 32 -8.89 .. -24.9 deg (~1/2 deg apart); spacing is uniform within a
  block (an approximation of the per-unit calibrated table, whose block endpoints these are).
- HDL-32E: +10.67 .. -30.67 deg in 1.333 deg steps (BlenSor).
- VLP-16: +15 .. -15 deg every 2 deg (the firmware's interleaved laser IDs are not reproduced;
  ring index is top-down here, unlike the ROS driver's bottom-up numbering).
Subsets (16/4-line inputs of the papers): keep rings with (ring - ring_offset) % ring_step == 0, so
HDL-64E with ring_step 4 keeps every 4th ring (16 lines), 16 keeps 4 lines; `ring_offset` -1 draws a
random offset per sample.

Radiometry and detection (HELIOS++ laser-radar equation for a beam fully intercepted by the
target, docs/sensors.md §1.4): received power P ~ rho_NIR * cos(theta) * exp(-2 a R) / R^2 (normalised:
rho = 1 at normal incidence, R = 1 m, no atmosphere -> P = 1). A return is detected with
probability sigmoid(ln(P / power_min) / detect_softness) x (1 - dropout). power_min = 5e-5 follows
the HDL-64E figures BlenSor quotes (50 m at rho 0.1 -> 4e-5, 120 m at rho 0.8 -> 5.6e-5).
Range noise: per-return Gaussian sigma `range_noise_m` (HDL-64E: +/-2 cm; BlenSor sigma 0.01 m) plus
a per-laser bias drawn per sample with sigma `laser_bias_m` (BlenSor: 0.078 m uncalibrated; a
calibrated unit is far better). Noise is along the ray, so each return keeps its ring elevation
exactly. Returns outside [range_min_m, range_max_m] (HDL-64E: ~0.9 m, 120 m) are dropped.
Intensity = rho_NIR * cos(theta) (a range-compensated reflectivity, as Velodyne calibrated
intensity approximates), in [0, 1].

Only the azimuth window that can reach camera 0's image is cast (performance): the camera's
frustum boundary, sampled at depths from `window_min_depth_m` to 1 km, is transformed into the
LiDAR frame and its azimuth (and elevation) span plus `window_margin_deg` bounds the rays; when the
span is not a proper window (camera looking near the LiDAR's vertical, or > 340 deg) the full
revolution is cast.

Extras: "points" (N, 3) float32 returns in camera 0's frame (all detected returns of the cast
window, on-image or not), "points_sensor" (N, 3) float32 the same returns in the LiDAR's own frame,
"T_cam_sensor" (4, 4) float64 LiDAR frame -> camera 0 frame, "ring" (N,) int32 index into the full
table, "intensity" (N,) float32, "pixel" (N,) int64 flat camera-0 pixel index of the return, -1 when
it projects outside the image or is hidden behind a nearer return in the same pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sensors import geometry
from sensors.base import GEOMETRY_READS, ModelSpec, RawDepth, finalize_depth
from sensors.params import require


def _hdl64e() -> np.ndarray:
    return np.concatenate([np.linspace(2.0, -8.53, 32), np.linspace(-8.89, -24.9, 32)])


ELEVATION_TABLES: dict[str, np.ndarray] = {
    "hdl64e": _hdl64e(),
    "hdl32e": np.linspace(10.67, -30.67, 32),
    "vlp16": np.linspace(15.0, -15.0, 16),
}

# LiDAR axes in camera-0 axes (columns): x_l = z_c, y_l = -x_c, z_l = -y_c.
R_CAM_LIDAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class LidarParams:
    """LiDAR parameters (angles in degrees, lengths in metres); see the module docstring."""

    table: str = "hdl64e"
    elevations_deg: tuple[float, ...] = ()
    ring_step: int = 1
    ring_offset: int = 0
    azimuth_step_deg: float = 0.1728
    azimuth_phase_random: bool = True
    offset_m: tuple[float, float, float] = (0.0, -0.08, -0.27)
    use_rig: bool = True
    range_min_m: float = 0.9
    range_max_m: float = 120.0
    range_noise_m: float = 0.01
    laser_bias_m: float = 0.0
    power_min: float = 5e-5
    detect_softness: float = 0.3
    dropout: float = 0.0
    atmosphere_per_m: float = 0.0
    window_min_depth_m: float = 1.0
    window_margin_deg: float = 1.0

    def __post_init__(self):
        tables = (*ELEVATION_TABLES, "custom")
        require(self.table in tables, "table", f"must be one of {', '.join(tables)}, got {self.table!r}")
        if self.table == "custom":
            require(len(self.elevations_deg) >= 1, "elevations_deg", "must list the ring elevations for table 'custom'")
            require(all(-90 < e < 90 for e in self.elevations_deg), "elevations_deg", "must lie in (-90, 90)")
        else:
            require(len(self.elevations_deg) == 0, "elevations_deg", "is only used with table 'custom'")
        n = len(self.elevations())
        require(1 <= self.ring_step <= n, "ring_step", f"must be in [1, {n}], got {self.ring_step}")
        require(-1 <= self.ring_offset < self.ring_step, "ring_offset",
                f"must be -1 (random) or in [0, ring_step), got {self.ring_offset}")
        require(0.01 <= self.azimuth_step_deg <= 5, "azimuth_step_deg",
                f"must be in [0.01, 5], got {self.azimuth_step_deg}")
        require(self.range_min_m >= 0, "range_min_m", f"must be >= 0, got {self.range_min_m}")
        require(self.range_max_m > self.range_min_m, "range_max_m",
                f"must be > range_min_m ({self.range_min_m}), got {self.range_max_m}")
        require(self.range_noise_m >= 0, "range_noise_m", "must be >= 0")
        require(self.laser_bias_m >= 0, "laser_bias_m", "must be >= 0")
        require(self.power_min >= 0, "power_min", "must be >= 0")
        require(self.detect_softness >= 0, "detect_softness", "must be >= 0")
        require(0 <= self.dropout < 1, "dropout", f"must be in [0, 1), got {self.dropout}")
        require(self.atmosphere_per_m >= 0, "atmosphere_per_m", "must be >= 0")
        require(self.window_min_depth_m > 0, "window_min_depth_m", "must be > 0")
        require(self.window_margin_deg >= 0, "window_margin_deg", "must be >= 0")

    def elevations(self) -> np.ndarray:
        """Full ring table in degrees, ring 0 first (highest)."""
        if self.table == "custom":
            return np.asarray(self.elevations_deg, np.float64)
        return ELEVATION_TABLES[self.table]


def lidar_pose(frame, p: LidarParams) -> np.ndarray:
    """T_world_lidar (Velodyne axes)."""
    if p.use_rig and "lidar" in (frame.rig or {}):
        return np.asarray(frame.rig["lidar"], np.float64)
    T_cam_lidar = np.eye(4)
    T_cam_lidar[:3, :3] = R_CAM_LIDAR
    T_cam_lidar[:3, 3] = p.offset_m
    return np.asarray(frame.T_world_cam, np.float64) @ T_cam_lidar


def kept_rings(p: LidarParams, rng: np.random.Generator) -> np.ndarray:
    """Indices of the rings this sample fires (every ring_step-th from the offset)."""
    n = len(p.elevations())
    off = int(rng.integers(p.ring_step)) if p.ring_offset < 0 else p.ring_offset
    return np.arange(off, n, p.ring_step)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def azimuth_window(frame, T_lidar_cam: np.ndarray, p: LidarParams):
    """(az_lo, az_hi, el_lo, el_hi) in radians of the rays that can reach camera 0's image, or
    None for "cast the full revolution"."""
    w, h = frame.width, frame.height
    n = 16
    us = np.concatenate([np.linspace(0, w, n), np.full(n, w), np.linspace(w, 0, n), np.zeros(n)])
    vs = np.concatenate([np.zeros(n), np.linspace(0, h, n), np.full(n, h), np.linspace(h, 0, n)])
    Kinv = np.linalg.inv(frame.K)
    rays = (Kinv @ np.stack([us, vs, np.ones_like(us)])).T  # unit-z camera rays through the border
    depths = p.window_min_depth_m * np.array([1.0, 2.0, 5.0, 20.0, 1e3 / p.window_min_depth_m])
    pts = (rays[None, :, :] * depths[:, None, None]).reshape(-1, 3)
    pl = geometry.transform(T_lidar_cam, pts)
    horiz = np.hypot(pl[:, 0], pl[:, 1])
    el = np.arctan2(pl[:, 2], horiz)
    if np.any(np.abs(el) > np.radians(80)):
        return None
    az = np.arctan2(pl[:, 1], pl[:, 0])
    axis = geometry.transform(T_lidar_cam, np.array([[0.0, 0.0, 1e3]]))[0]
    a0 = math.atan2(axis[1], axis[0])
    rel = _wrap(az - a0)
    margin = math.radians(p.window_margin_deg)
    lo, hi = rel.min() - margin, rel.max() + margin
    if hi - lo > math.radians(340):
        return None
    return a0 + lo, a0 + hi, el.min() - margin, el.max() + margin


def simulate_lidar(frame, p: LidarParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    """One LiDAR sweep projected into camera 0 (module docstring)."""
    if depth is not None:
        raise ValueError("LiDAR is a source sensor: it measures the scene and cannot act on another model's depth")
    if frame.raycaster is None:
        raise ValueError("LiDAR needs frame.raycaster to cast its rays")
    T_wl = lidar_pose(frame, p)
    T_cw = np.linalg.inv(np.asarray(frame.T_world_cam, np.float64))
    T_cl = T_cw @ T_wl
    rings = kept_rings(p, rng)
    step = math.radians(p.azimuth_step_deg)
    phase = float(rng.uniform(0, step)) if p.azimuth_phase_random else 0.0
    win = azimuth_window(frame, np.linalg.inv(T_cl), p)
    if win is None:
        k = np.arange(int(round(2 * np.pi / step)))
    else:
        az_lo, az_hi, el_lo, el_hi = win
        k = np.arange(math.ceil((az_lo - phase) / step), math.floor((az_hi - phase) / step) + 1)
        el_all = np.radians(p.elevations()[rings])
        rings = rings[(el_all >= el_lo) & (el_all <= el_hi)]
    az = phase + k * step
    el = np.radians(p.elevations()[rings])
    bias = (p.laser_bias_m * rng.standard_normal(len(p.elevations())))[rings] if p.laser_bias_m > 0 else None
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    d_l = np.stack([np.broadcast_to(ce * np.cos(az)[None, :], (len(el), len(az))),
                    np.broadcast_to(ce * np.sin(az)[None, :], (len(el), len(az))),
                    np.broadcast_to(se, (len(el), len(az)))], axis=-1).reshape(-1, 3)
    ring_of_ray = np.repeat(rings, len(az)).astype(np.int32)
    dirs_w = geometry.rotate(T_wl, d_l)
    origins = np.ascontiguousarray(np.broadcast_to(T_wl[:3, 3], dirs_w.shape))
    hits = frame.raycaster.cast(origins, np.ascontiguousarray(dirs_w))
    hit = np.asarray(hits.hit, bool)
    R = np.asarray(hits.range, np.float64)
    cos_inc = np.clip(-(np.asarray(hits.normal, np.float64) * dirs_w).sum(axis=1), 0, 1)
    rho = np.asarray(hits.nir_reflectance, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        power = rho * cos_inc * np.exp(-2 * p.atmosphere_per_m * R) / (R * R)
        if p.detect_softness > 0:
            z = np.log(power / p.power_min) / p.detect_softness if p.power_min > 0 else np.inf
            p_det = 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))
        else:
            p_det = (power >= p.power_min).astype(np.float64)
    p_det = np.where(hit & (cos_inc > 0), np.nan_to_num(p_det, nan=0.0), 0.0) * (1 - p.dropout)
    u = rng.random(len(R))
    R_meas = R + p.range_noise_m * rng.standard_normal(len(R))
    if bias is not None:
        R_meas = R_meas + np.repeat(bias, len(az))
    keep = hit & (u < p_det) & (R_meas >= p.range_min_m) & (R_meas <= p.range_max_m)
    idx = np.flatnonzero(keep)
    pts_l = d_l[idx] * R_meas[idx, None]
    pts_c = geometry.transform(T_cl, pts_l)
    depth_img, winners, pix = geometry.zbuffer_camera0(pts_c, frame)  # through camera 0's lens, if any
    pixel = np.full(len(idx), -1, np.int64)
    pixel[winners] = pix
    extras = {
        "points": pts_c.astype(np.float32),
        "ring": ring_of_ray[idx],
        "intensity": np.clip(rho[idx] * cos_inc[idx], 0, 1).astype(np.float32),
        "pixel": pixel,
        "points_sensor": pts_l.astype(np.float32),
        "T_cam_sensor": T_cl,
    }
    return RawDepth(finalize_depth(depth_img), extras)


def lidar_reads(_params: LidarParams) -> tuple[str, ...]:
    return GEOMETRY_READS


MODEL = ModelSpec(LidarParams, simulate_lidar, True, lidar_reads)
