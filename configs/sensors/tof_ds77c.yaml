description: >
  Vzense DS77C Pro-like ToF (940 nm VCSEL flood, 640x480, 70x50 deg FOV, 0.15-5 m working range:
  vendor datasheet figures, from memory, unverified), here registered to camera 0's grid and
  co-located (the fast path; `frame.rig["tof"]` moves it). Amplitude unit: rho=1, normal incidence,
  on axis, 1 m -> A=1. amplitude_min 0.02 puts the no-return boundary at rho 0.045 at 1.5 m
  (black mailer rho 0.03 -> A=0.013 vanishes; black-dyed board rho 0.05-0.1 returns weakly and
  noisily; cardboard rho 0.6 -> A=0.27 returns) and rho 0.5 at 5 m (the datasheet range on bright
  targets). Residual illumination falloff cos(alpha)^1 (flood illuminator shaped for a flat field):
  a concrete floor (rho 0.3) 2.6 m below returns out to ~35 deg off axis and fades in the corners.
  sigma0 2 mm at A=0.3 (cardboard at 1.5 m) grows to 3 cm at the threshold (Azure Kinect:
  sigma <= 17 mm, Toelgyessy et al. 2021). Saturation at A=8 (rho 0.9 closer than ~0.34 m). No built-in flying-pixel filter (mixed pixels kept); 1 cm
  multipath bias in enclosed concave corners.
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
  edge_filter_m: 0.0
  multipath_bias_m: 0.01
  multipath_window_px: 7
