description: >
  Vzense DS77C Pro-like ToF (940 nm VCSEL flood, 640x480, 70x50 deg FOV, 0.15-5 m working range:
  vendor datasheet figures, from memory, unverified), here registered to camera 0's grid and
  co-located unless `frame.rig["tof"]` moves it (scenes.warehouse mounts it 2-5 cm beside camera
  0). Amplitude unit: rho=1, normal incidence, on axis, 1 m -> A=1. Calibrated (docs/tof.md,
  "Calibration of tof_ds77c") to the paper's real DS77C captures, where black packages are missing
  entirely at every working height: amplitude_min 0.02 keeps the floor's falloff toward the
  corners (concrete rho 0.3 about 2.6 m below returns out to ~35 deg off axis and fades in the
  corners, residual illumination falloff cos(alpha)^1 of a flood illuminator shaped for a flat
  field) and a distance-compensated reflectivity gate 0.06 (rho_est = A R^2 / cos^n alpha, the O3R's
  CONF_REFLECTIVITY kind of test) removes black surfaces (rho < 0.045) at 1-2.5 m while cardboard
  (rho >= 0.5, rho_est >= 0.38 at 40 deg incidence) stays; an isolated-pixel filter (< 2 of 8
  valid neighbours) removes the speckle the noisy amplitude leaves near the thresholds. Specular
  term on, with the material table's NIR roughness of black films (0.8-0.95 at the ToF footprint,
  docs/materials.md), so black mailers no longer glint; glossy tape and metals return only near the
  mirror direction (docs/tof.md). sigma0 2 mm at A=0.3 (cardboard at 1.5 m) grows to 3 cm at the
  threshold (Azure Kinect: sigma <= 17 mm, Toelgyessy et al. 2021). Saturation at A=8 (rho 0.9
  closer than ~0.34 m). No flying-pixel filter (mixed pixels kept); 1 cm multipath bias in
  enclosed concave corners.
  Phase (docs/tof.md, "Modulation"): two modulation frequencies, 100 and 80 MHz (unambiguous 1.50 and
  1.87 m, 7.49 m together; the DS77C's set is not published, an assumption), unwrapped by the closest
  wrap counts; no unwrap filter (Vzense documents none). Noise: the shot-noise law with its floor N0 = 0.1
  (sigma at B = 0 as calibrated where the floor dominates: +10 % at the amplitude threshold, x2 at A = 0.3
  where the return dominates, docs/tof.md) and the ambient pass at
  940 nm (40 nm filter, illuminator 2 W/m^2 at 1 m, engineering estimates); the confidence ("noise")
  step at 5 cm removes what sunlight's shot noise spoils (Vzense SDK confidence filter, from memory).
model: tof
params:
  grid: camera
  width: 640
  height: 480
  hfov_deg: 70.0
  vfov_deg: 50.0
  offset_m: [0.0, 0.0, 0.0]
  exposure: 1.0
  falloff_exponent: 1.0
  specular: true
  amplitude_min: 0.02
  amplitude_max: 8.0
  amplitude_noise_rel: 0.05
  sigma0_m: 0.002
  amplitude_ref: 0.3
  noise_exponent: 1.0
  range_min_m: 0.15
  range_max_m: 5.0
  mixed_pixels: true
  edge_jump_rel: 0.05
  multipath_bias_m: 0.01
  multipath_window_px: 7
  filters: [low_amplitude, saturation, range, noise, reflectivity, flying, isolated]
  reflectivity_min: 0.06
  edge_filter_m: 0.0
  isolated_min_neighbours: 2
  modulation_mhz: [100.0, 80.0]
  noise_law: shot
  noise_floor: 0.1
  max_noise_m: 0.05
  ambient: true
  wavelength_nm: 940.0
  filter_fwhm_nm: 40.0
  illuminator_w_m2: 2.0
  ambient_spp: 2
  noise_draws: pixel   # every draw over the whole ToF grid: a pixel's noise depends on its position only (docs/tof.md, "On the fly vs baked")
  reproject_fill: true   # one-pixel gaps of the reprojection between samples of one surface take the nearer (docs/tof.md, "Calibration of tof_ds77c")
