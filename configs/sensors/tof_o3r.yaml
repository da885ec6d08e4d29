description: >
  ifm O3R225-like ToF head (940 nm, 224x172 px, 105x78 deg wide-angle lens; figures from ifm's
  product pages, from memory, unverified), on its own native grid with a 3 cm baseline to camera 0
  (its own mount; unverified), so its returns are cast and reprojected: a coarse regular lattice in
  camera 0. A wide lens spreads the flood illumination: exposure 0.8 and a strong cos^3 periphery
  falloff (a wide field loses signal at the edges, Azure Kinect SDK #620 for WFOV). The processing
  chain and its reason bits are the O3R confidence image's (ifm3d docs, "The confidence image"):
  minimum amplitude (CONF_LOWAMP), saturation (CONF_SATURATED), measurement range
  (CONF_INVALID_RANGE), reflectivity below threshold (CONF_REFLECTIVITY), mixed pixels
  (CONF_MIXEDPIXEL), isolated pixels (CONF_ISOLATED) and the stray-light filter's halo around very
  bright objects (CONF_DYNAMIC_AMPLITUDE; diParam.enableStrayLight, ifm3d docs "Stray Light
  Filter"), here enabled. Thresholds are engineering choices in the model's amplitude unit (see
  docs/tof.md): the O3R's own defaults are in device units and not published as reflectances.
  Phase (docs/tof.md, "Modulation"): two frequencies, 80 and 60 MHz (unambiguous 1.87 and 2.50 m,
  7.49 m together; an assumption: ifm publishes ranges per mode, not frequencies), with the O3R's
  plausibility bit for pixels whose frequencies disagree (unwrap step, chi > 3, CONF_UNPLAUSIBLE).
  Noise: the shot-noise law, N0 = 0.1; the ambient pass at 940 nm (40 nm filter, a wide-field
  illuminator of 1 W/m^2 at 1 m, engineering estimates) and the O3R's "distance noise threshold
  exceeded" confidence test (noise step, 6 cm).
model: tof
params:
  grid: native
  width: 224
  height: 172
  hfov_deg: 105.0
  vfov_deg: 78.0
  offset_m: [0.03, 0.0, 0.0]
  exposure: 0.8
  falloff_exponent: 3.0
  specular: true
  specular_f0: 0.04
  amplitude_min: 0.015
  amplitude_max: 3.0
  amplitude_noise_rel: 0.05
  sigma0_m: 0.003
  amplitude_ref: 0.3
  noise_exponent: 1.0
  range_min_m: 0.1
  range_max_m: 4.0
  mixed_pixels: true
  edge_jump_rel: 0.05
  multipath_bias_m: 0.01
  multipath_window_px: 5
  filters: [low_amplitude, saturation, unwrap, range, noise, reflectivity, flying, isolated, halo]
  reflectivity_min: 0.06
  edge_filter_m: 0.1
  isolated_min_neighbours: 2
  halo_fraction: 0.05
  halo_sigma_px: 4.0
  halo_ratio: 0.5
  modulation_mhz: [80.0, 60.0]
  unwrap_max_chi: 3.0
  noise_law: shot
  noise_floor: 0.1
  max_noise_m: 0.06
  ambient: true
  wavelength_nm: 940.0
  filter_fwhm_nm: 40.0
  illuminator_w_m2: 1.0
  ambient_spp: 2
  noise_draws: pixel   # every draw over the whole ToF grid: a pixel's noise depends on its position only (docs/tof.md, "On the fly vs baked")
