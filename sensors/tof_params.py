"""ToF sensor parameters (`ToFParams`) and their range checks.

What each parameter models, and the step of the chain it drives, is in sensors.tof's docstring and
docs/tof.md; amplitudes are in the normalised unit defined there (A = 1 for rho = 1 at normal
incidence on axis at 1 m with exposure 1), lengths in metres, angles in degrees, sizes in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

from scenes import distortion as lens
from sensors.errors import SensorConfigError
from sensors.params import added_field, require
from sensors.tof_filters import DEFAULT_STEPS, STEPS

GRIDS = ("camera", "native", "scaled")
NOISE_LAWS = ("power", "shot")
MULTIPATH = ("estimate", "traced")
NOISE_DRAWS = ("compact", "pixel")
WAVELENGTHS_NM = (850.0, 940.0)  # the bands scenes.scene.Light.nir gives emitters' radiance in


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
        halo_fraction, unwrap_max_chi) does nothing.
    modulation_mhz: the AMCW modulation frequencies (sensors.tof_phase): () = the phase is not
        modelled (no wrapping; datasets made before it); one frequency wraps the range at c / (2 f);
        two or more are unwrapped together (the wrap counts that agree best), up to c / (2 gcd(f)).
    unwrap_max_chi: the `unwrap` step's test: the frequencies' disagreement after unwrapping, in units
        of its expected noise (0 = off).
    noise_law: "power" = sigma0_m (amplitude_ref / A)^noise_exponent (datasets made before the ambient
        model); "shot" = sigma0_m (amplitude_ref / A) sqrt(1 + (A + B) / noise_floor), B the ambient
        level, noise_floor N0 the sensor's own floor in amplitude units (docs/tof.md, "Noise").
    ambient: ask the renderer for the ambient pass (scenes.frame.SensorPass "ambient") at
        wavelength_nm (850 or 940) and turn its radiance into B = exposure cos^n(alpha) pi L
        filter_fwhm_nm / illuminator_w_m2, illuminator_w_m2 being the ToF illuminator's in-band
        irradiance on axis at 1 m (so B is in the amplitude unit); ambient_spp samples per emitter, the pass
        rendered at every ambient_stride-th pixel (irradiance varies slowly over a surface).
    multipath: "estimate" = the image-space concave-corner bias (`multipath_bias_m`); "traced" = the
        renderer's multipath pass (sensors.tof_multipath; needs modulation_mhz), multipath_spp bounce
        directions at every multipath_stride-th pixel, the estimate standing in where the pass is absent.
    noise_draws: how the random draws map to pixels. "compact" (datasets made before) draws only what
        the pixels that need it use (the mixed-pixel coverage of the edge pixels, the amplitude noise of
        the pixels near a threshold), so one more edge pixel shifts every later draw; "pixel" draws each
        over the whole ToF grid in a fixed order, so a pixel's noise depends on the generator and its
        position only: two runs of one preset on slightly different geometry (the baked column and the
        on-the-fly run from a shard) share their noise wherever they see the same pixel.
    reproject_fill: on the reprojection path, a camera-0 pixel no ToF sample landed in, between two
        samples of one surface, takes the nearer of them (`sensors.tof.fill_gaps`: the footprint a
        registration to the colour camera rasterizes); for ToF grids as fine as camera 0's (off: such
        pixels stay INVALID, as in datasets made before).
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
    # added after datasets were made (sensors.params.added_field): the defaults are their behaviour
    modulation_mhz: tuple[float, ...] = added_field(())
    unwrap_max_chi: float = added_field(0.0)
    noise_law: str = added_field("power")
    noise_floor: float = added_field(1.0)
    ambient: bool = added_field(False)
    wavelength_nm: float = added_field(940.0)
    filter_fwhm_nm: float = added_field(40.0)
    illuminator_w_m2: float = added_field(2.0)
    ambient_spp: int = added_field(2)
    ambient_stride: int = added_field(2)
    multipath: str = added_field("estimate")
    multipath_spp: int = added_field(16)
    multipath_stride: int = added_field(2)
    noise_draws: str = added_field("compact")
    reproject_fill: bool = added_field(False)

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
        require(all(1.0 <= f <= 1000.0 for f in self.modulation_mhz), "modulation_mhz",
                f"must be frequencies in [1, 1000] MHz, got {list(self.modulation_mhz)}")
        require(len(set(self.modulation_mhz)) == len(self.modulation_mhz) and len(self.modulation_mhz) <= 4,
                "modulation_mhz", f"must list at most 4 distinct frequencies, got {list(self.modulation_mhz)}")
        require(self.unwrap_max_chi >= 0, "unwrap_max_chi", "must be >= 0 (0 = step off)")
        require(self.noise_law in NOISE_LAWS, "noise_law", f"must be one of {', '.join(NOISE_LAWS)}, "
                f"got {self.noise_law!r}")
        require(self.noise_floor > 0, "noise_floor", f"must be > 0 (amplitude units), got {self.noise_floor}")
        require(self.wavelength_nm in WAVELENGTHS_NM, "wavelength_nm",
                f"must be one of {', '.join(f'{w:g}' for w in WAVELENGTHS_NM)} (the bands emitters are given in), "
                f"got {self.wavelength_nm}")
        require(self.filter_fwhm_nm > 0, "filter_fwhm_nm", f"must be > 0, got {self.filter_fwhm_nm}")
        require(self.illuminator_w_m2 > 0, "illuminator_w_m2", f"must be > 0, got {self.illuminator_w_m2}")
        require(1 <= self.ambient_spp <= 64, "ambient_spp", f"must be in [1, 64], got {self.ambient_spp}")
        require(1 <= self.ambient_stride <= 8, "ambient_stride", f"must be in [1, 8], got {self.ambient_stride}")
        require(self.multipath in MULTIPATH, "multipath",
                f"must be one of {', '.join(MULTIPATH)}, got {self.multipath!r}")
        require(self.multipath != "traced" or bool(self.modulation_mhz), "multipath",
                "'traced' needs modulation_mhz (the phase of each path is taken at the modulation frequencies)")
        require(1 <= self.multipath_spp <= 256, "multipath_spp", f"must be in [1, 256], got {self.multipath_spp}")
        require(self.noise_draws in NOISE_DRAWS, "noise_draws",
                f"must be one of {', '.join(NOISE_DRAWS)}, got {self.noise_draws!r}")
        require(1 <= self.multipath_stride <= 8, "multipath_stride", f"must be in [1, 8], got {self.multipath_stride}")
