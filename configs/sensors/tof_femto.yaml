description: >
  Orbbec Femto Bolt / Azure Kinect-like ToF in NFOV unbinned mode (850 nm, 640x576, 75x65 deg,
  0.5-3.86 m operating range, Microsoft Azure Kinect hardware specification; the Femto Bolt
  reproduces the Azure Kinect depth modes, Orbbec product page, from memory, unverified), native
  grid with a 32 mm baseline (order of the depth-to-colour extrinsics; unverified), cast and
  reprojected. Invalidation as the Azure Kinect depth engine documents it (Azure Kinect depth
  camera docs, from memory): low signal (amplitude threshold: black hair and headsets vanish at
  IR ~40-80, SDK #1394), saturation, outside the illuminated/operating range, and edge pixels
  against a far background (SDK #1156; BlenderProc's Kinect-Azure rule: jumps > 0.8 m); plus a
  speckle (isolated pixel) filter. No reflectivity gate: a distance-limited camera, whose dark
  surfaces drop out with distance and toward the periphery (SDK #1570), exposure 1.5 with a cos^2
  falloff (NFOV concentrates the emitter, SDK #620). Random noise sigma 1.5 mm at A=0.3 (<= 17 mm
  at the threshold, Toelgyessy et al. 2021). Specular floors / glossy furniture lose their return
  off the mirror direction (field reports of the Femto Bolt indoors).
  Phase (docs/tof.md, "Modulation"): AMCW at two frequencies, 200 and 140 MHz (unambiguous 0.75 and
  1.07 m, 7.49 m together; the Azure Kinect's sensor modulates at up to 320 MHz, Bamji et al. ISSCC
  2018, but its set is not published: an assumption), and the depth engine's invalidation of pixels
  whose frequencies disagree (the unwrap step, chi > 3). Noise: the shot-noise law, floor N0 = 0.1, and
  the ambient pass at 850 nm (40 nm filter, illuminator 2 W/m^2 at 1 m, engineering estimates); no
  confidence threshold is documented, so sunlight acts through the noise and saturation (A + B).
model: tof
params:
  grid: native
  width: 640
  height: 576
  hfov_deg: 75.0
  vfov_deg: 65.0
  offset_m: [0.032, 0.0, 0.0]
  exposure: 1.5
  falloff_exponent: 2.0
  specular: true
  specular_f0: 0.04
  amplitude_min: 0.04
  amplitude_max: 8.0
  amplitude_noise_rel: 0.05
  sigma0_m: 0.0015
  amplitude_ref: 0.3
  noise_exponent: 1.0
  range_min_m: 0.5
  range_max_m: 3.86
  mixed_pixels: true
  edge_jump_rel: 0.05
  multipath_bias_m: 0.01
  multipath_window_px: 7
  filters: [low_amplitude, saturation, unwrap, range, flying, isolated]
  edge_filter_m: 0.8
  isolated_min_neighbours: 2
  modulation_mhz: [200.0, 140.0]
  unwrap_max_chi: 3.0
  noise_law: shot
  noise_floor: 0.1
  ambient: true
  wavelength_nm: 850.0
  filter_fwhm_nm: 40.0
  illuminator_w_m2: 2.0
  ambient_spp: 2
  noise_draws: pixel   # every draw over the whole ToF grid: a pixel's noise depends on its position only (docs/tof.md, "On the fly vs baked")
