"""ToF sensor parameters (`ToFParams`) and their range checks.

What each parameter models, and the step of the chain it drives, is in sensors.tof's docstring and
docs/tof.md; amplitudes are in the normalised unit defined there (A = 1 for rho = 1 at normal
incidence on axis at 1 m with exposure 1), lengths in metres, angles in degrees, sizes in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

from scenes import distortion as lens
from sensors.errors import SensorConfigError
from sensors.params import require
from sensors.tof_filters import DEFAULT_STEPS, STEPS

GRIDS = ("camera", "native", "scaled")


@dataclass(frozen=True)
class ToFParams:
    """ToF sensor parameters (units in the names; amplitudes in the normalised unit above).

    grid: "camera" = camera 0's K, resolution and distortion; "native" = width x height with
        `intrinsics` (fx, fy, cx, cy in pixels, this project's pixel-centre convention) or, when
        empty, fields of view hfov_deg x vfov_deg with a centred principal point; "scaled" =
        camera 0's field of view on a grid `grid_scale` times as fine (e.g. 0.447 -> 20 % of camera
        0's pixel count).
    distortion: the ToF lens's Brown-Conrady coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]),
        OpenCV's order, for the native / scaled grids (scenes.distortion); () = none.
    offset_m: ToF optical centre in camera 0's frame when `frame.rig` has no "tof" pose (or
        `use_rig` is false); axes parallel to camera 0. `frame.rig["tof"]` is T_world_tof with
        OpenCV axes (x right, y down, z along the optical axis), as scenes.warehouse writes it.
    specular / specular_f0: the GGX specular term and the dielectric Fresnel reflectance at normal
        incidence (sensors.tof_radiometry).
    filters: the invalidation steps, run in this order (sensors.tof_filters.STEPS); a step whose
        threshold is 0 (max_noise_m, reflectivity_min, edge_filter_m, isolated_min_neighbours,
        halo_fraction) does nothing.
    """

    grid: str = "camera"
    width: int = 640
    height: int = 480
    hfov_deg: float = 70.0
    vfov_deg: float = 50.0
    intrinsics: tuple[float, ...] = ()
    distortion: tuple[float, ...] = ()
    grid_scale: float = 1.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    use_rig: bool = True
    exposure: float = 1.0
    falloff_exponent: float = 1.0
    specular: bool = True
    specular_f0: float = 0.04
    amplitude_min: float = 0.02
    amplitude_max: float = 8.0
    amplitude_noise_rel: float = 0.05
    sigma0_m: float = 0.002
    amplitude_ref: float = 0.3
    noise_exponent: float = 1.0
    range_min_m: float = 0.15
    range_max_m: float = 5.0
    mixed_pixels: bool = True
    edge_jump_rel: float = 0.05
    multipath_bias_m: float = 0.0
    multipath_window_px: int = 7
    filters: tuple[str, ...] = DEFAULT_STEPS
    max_noise_m: float = 0.0
    reflectivity_min: float = 0.0
    edge_filter_m: float = 0.0
    isolated_min_neighbours: int = 0
    halo_fraction: float = 0.0
    halo_sigma_px: float = 6.0
    halo_ratio: float = 1.0

    def __post_init__(self):
        require(self.grid in GRIDS, "grid", f"must be one of {', '.join(GRIDS)}, got {self.grid!r}")
        require(self.width >= 1 and self.height >= 1, "width/height", "must be >= 1")
        require(0 < self.hfov_deg < 180, "hfov_deg", f"must be in (0, 180), got {self.hfov_deg}")
        require(0 < self.vfov_deg < 180, "vfov_deg", f"must be in (0, 180), got {self.vfov_deg}")
        require(len(self.intrinsics) in (0, 4), "intrinsics",
                f"must be empty or [fx, fy, cx, cy] (pixels), got {len(self.intrinsics)} entries")
        require(not self.intrinsics or (self.intrinsics[0] > 0 and self.intrinsics[1] > 0), "intrinsics",
                f"focal lengths fx, fy must be > 0, got {self.intrinsics[:2]}")
        try:
            lens.check_distortion(self.distortion, "parameter 'distortion'")
        except ValueError as e:
            raise SensorConfigError(str(e)) from None
        require(self.grid != "camera" or not any(self.distortion), "distortion",
                "belongs to a native or scaled ToF grid (grid 'camera' uses camera 0's lens)")
        require(0 < self.grid_scale <= 4, "grid_scale", f"must be in (0, 4], got {self.grid_scale}")
        require(self.exposure > 0, "exposure", f"must be > 0, got {self.exposure}")
        require(self.falloff_exponent >= 0, "falloff_exponent", "must be >= 0")
        require(0 <= self.specular_f0 <= 1, "specular_f0", f"must be in [0, 1], got {self.specular_f0}")
        require(self.amplitude_min >= 0, "amplitude_min", f"must be >= 0, got {self.amplitude_min}")
        require(self.amplitude_max > self.amplitude_min, "amplitude_max",
                f"must be > amplitude_min ({self.amplitude_min}), got {self.amplitude_max}")
        require(self.amplitude_noise_rel >= 0, "amplitude_noise_rel", "must be >= 0")
        require(self.sigma0_m >= 0, "sigma0_m", f"must be >= 0, got {self.sigma0_m}")
        require(self.amplitude_ref > 0, "amplitude_ref", "must be > 0")
        require(self.noise_exponent >= 0, "noise_exponent", "must be >= 0")
        require(self.range_min_m >= 0, "range_min_m", f"must be >= 0, got {self.range_min_m}")
        require(self.range_max_m > self.range_min_m, "range_max_m",
                f"must be > range_min_m ({self.range_min_m}), got {self.range_max_m}")
        require(self.edge_jump_rel > 0, "edge_jump_rel", "must be > 0")
        require(self.multipath_bias_m >= 0, "multipath_bias_m", "must be >= 0")
        require(self.multipath_window_px >= 3 and self.multipath_window_px % 2 == 1, "multipath_window_px",
                "must be an odd integer >= 3")
        unknown = [s for s in self.filters if s not in STEPS]
        require(not unknown, "filters", f"unknown step {unknown[0]!r} (valid: {', '.join(STEPS)})" if unknown else "")
        require(len(set(self.filters)) == len(self.filters), "filters", f"lists a step twice: {list(self.filters)}")
        require(self.max_noise_m >= 0, "max_noise_m", "must be >= 0 (0 = step off)")
        require(self.reflectivity_min >= 0, "reflectivity_min", "must be >= 0 (0 = step off)")
        require(self.edge_filter_m >= 0, "edge_filter_m", "must be >= 0 (0 = filter off)")
        require(0 <= self.isolated_min_neighbours <= 8, "isolated_min_neighbours",
                f"must be in [0, 8] (of 8 neighbours; 0 = off), got {self.isolated_min_neighbours}")
        require(self.halo_fraction >= 0, "halo_fraction", "must be >= 0 (0 = off)")
        require(self.halo_sigma_px > 0, "halo_sigma_px", f"must be > 0, got {self.halo_sigma_px}")
        require(self.halo_ratio > 0, "halo_ratio", f"must be > 0, got {self.halo_ratio}")
