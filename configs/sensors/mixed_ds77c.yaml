description: >
  The paper's Mixed pattern (Logistic-Black): DS77C radiometry and noise (as tof_ds77c) on a ToF
  grid 0.447x camera 0's resolution (20 % of its pixels, the ~20 % density the paper reports for
  640x480 ToF depth in the 1448x1048 RGB crop) with a 5 cm baseline, reprojected with a z-buffer:
  absorption holes on black packages + resolution sparsity + parallax shadows. The filter chain
  (reflectivity gate, isolated pixels on the ToF's own grid) is tof_ds77c's.
  Phase, noise law, ambient light and the confidence step as tof_ds77c.
model: mixed
params:
  grid: scaled
  grid_scale: 0.4472135955
  offset_m: [0.05, 0.0, 0.0]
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
