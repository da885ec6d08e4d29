description: >
  A ToF family, not one camera: every sample draws its own camera from ranges that contain the
  shipped presets (tof_ds77c, tof_kinect_nfov, tof_femto, tof_o3r, mixed_ds77c's grid) and the
  vendor figures in docs/tof.md ("Randomized presets" gives each range and its source). Train on it
  for a camera that was never simulated exactly. Grid: camera 0's, a native grid of one of the
  vendors' resolutions and fields of view, or camera 0's field of view scaled 0.35-1x. Pose: where
  the scene mounts a ToF (scenes.warehouse's rig["tof"], camera.tof_baseline 2-5 cm) the rig wins
  (use_rig); elsewhere the drawn offset_m (0-6 cm along x) is the baseline. The full O3R chain runs,
  each step's threshold drawn, 0 = that step off (reflectivity gate, flying-pixel and isolated-pixel
  filters, stray-light halo).
model: tof
params:
  grid: {choice: [camera, native, scaled]}
  width,height,hfov_deg,vfov_deg:
    choice:
      - [640, 480, 70.0, 50.0]      # Vzense DS77C Pro (tof_ds77c's lens on a native grid)
      - [640, 576, 75.0, 65.0]      # Azure Kinect / Femto Bolt NFOV unbinned (tof_kinect_nfov, tof_femto)
      - [320, 288, 75.0, 65.0]      # Azure Kinect NFOV 2x2 binned
      - [512, 512, 120.0, 120.0]    # Azure Kinect WFOV 2x2 binned
      - [224, 172, 105.0, 78.0]     # ifm O3R225 (tof_o3r)
      - [320, 240, 90.0, 70.0]      # PMD / Basler blaze class (docs/tof.md)
  grid_scale: {uniform: [0.35, 1.0]}
  offset_m: {uniform: [[0.0, 0.0, 0.0], [0.06, 0.0, 0.0]]}
  use_rig: true
  exposure: {uniform: [0.8, 1.5]}
  falloff_exponent: {uniform: [1.0, 3.0]}
  specular: {choice: [true, false]}
  specular_f0: 0.04
  amplitude_min: {log_uniform: [0.01, 0.05]}
  amplitude_max: {uniform: [3.0, 8.0]}
  amplitude_noise_rel: {uniform: [0.03, 0.08]}
  sigma0_m: {log_uniform: [0.001, 0.005]}
  amplitude_ref: 0.3
  noise_exponent: {uniform: [0.5, 1.5]}
  range_min_m: {uniform: [0.1, 0.5]}
  range_max_m: {uniform: [3.5, 6.0]}
  mixed_pixels: true
  edge_jump_rel: 0.05
  multipath_bias_m: {uniform: [0.0, 0.015]}
  multipath_window_px: {choice: [5, 7]}
  filters: [low_amplitude, saturation, unwrap, range, noise, reflectivity, flying, isolated, halo]
  max_noise_m: {choice: [0.0, 0.05, 0.06, 0.1]}   # the confidence (noise) step: DS77C 5 cm, O3R 6 cm, Kinect off
  # phase (docs/tof.md "Modulation"): the presets' pairs, the Kinect v2's triple, two single frequencies
  modulation_mhz: {choice: [[100.0, 80.0], [200.0, 140.0], [80.0, 60.0], [16.0, 80.0, 120.0], [30.0], [20.0]]}
  unwrap_max_chi: {choice: [0.0, 3.0]}
  noise_law: {choice: [power, shot]}
  noise_floor: {log_uniform: [0.05, 1.0]}     # the presets' 0.1 inside
  # ambient light (docs/tof.md "Ambient light"): the scene's emitters in the band, through the filter
  ambient: true
  wavelength_nm: {choice: [850.0, 940.0]}
  filter_fwhm_nm: {uniform: [20.0, 60.0]}
  illuminator_w_m2: {log_uniform: [0.5, 4.0]}
  ambient_spp: 2
  ambient_stride: 2
  # multipath: the image-space estimate above, as every preset; `traced` (the renderer's pass) is opt-in
  # per preset for its cost (docs/tof.md "Multipath")
  multipath: estimate
  noise_draws: pixel   # every draw over the whole ToF grid (docs/tof.md, "On the fly vs baked")
  reflectivity_min: {choice: [0.0, 0.04, 0.06, 0.08]}
  edge_filter_m: {choice: [0.0, 0.1, 0.3, 0.8]}
  isolated_min_neighbours: {uniform: [0, 3]}
  halo_fraction: {choice: [0.0, 0.0, 0.05]}   # off in two draws of three (only the O3R has it)
  halo_sigma_px: {uniform: [3.0, 6.0]}
  halo_ratio: {uniform: [0.5, 1.0]}
