description: >
  Azure Kinect NFOV-unbinned-like ToF (850 nm, 640x576, 75x65 deg, 0.5-3.86 m operating range,
  12.8 ms exposure: Microsoft hardware specification), on its own native grid with a ~32 mm
  baseline to camera 0 (order of the depth-to-colour extrinsics; unverified), so its returns are
  cast and reprojected with a z-buffer. The narrow FOV concentrates the emitter (more signal per
  pixel than WFOV, SDK #620): exposure 1.5 with amplitude_min 0.03 (rho 0.045 needed at 1.5 m); a
  stronger cos^2 periphery falloff (black bricks drop out toward the edge, SDK #1570). Edge pixels with jumps > 0.8 m are invalidated
  (BlenderProc's Kinect-Azure rule; SDK #1156), smaller jumps stay as mixed pixels. Random noise
  sigma 1.5 mm at A=0.3 (<= 17 mm at the threshold, Toelgyessy et al. 2021).
  Returns are point-splatted into camera 0: where the ToF's pixels are coarser than camera 0's
  the lattice leaves 1-pixel gaps (the Azure SDK's depth-to-colour transform would interpolate).
  Amplitude with the GGX specular term (docs/tof.md): glossy surfaces return only near the mirror
  direction. Default chain (low amplitude, saturation, range, flying pixels).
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
  amplitude_min: 0.03
  amplitude_max: 8.0
  amplitude_noise_rel: 0.05
  sigma0_m: 0.0015
  amplitude_ref: 0.3
  noise_exponent: 1.0
  range_min_m: 0.5
  range_max_m: 3.86
  mixed_pixels: true
  edge_jump_rel: 0.05
  edge_filter_m: 0.8
  multipath_bias_m: 0.01
  multipath_window_px: 7
  modulation_mhz: [200.0, 140.0]
  unwrap_max_chi: 3.0
  noise_law: shot
  noise_floor: 0.1
  ambient: true
  wavelength_nm: 850.0
  filter_fwhm_nm: 40.0
  illuminator_w_m2: 2.0
  ambient_spp: 2
  filters: [low_amplitude, saturation, unwrap, range, flying]
  noise_draws: pixel   # every draw over the whole ToF grid: a pixel's noise depends on its position only (docs/tof.md, "On the fly vs baked")
