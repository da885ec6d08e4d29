description: >
  Velodyne VLP-16: 16 rings -15 .. +15 deg every 2 deg, 0.2 deg azimuth at 600 RPM (1800 columns),
  0.09-100 m, sigma 1.5 cm per return (HELIOS++ 0.03 m accuracy taken as ~2 sigma); a 100 m unit
  is a little less sensitive than the HDL-64E (power_min 1e-4: rho 0.1 detected to ~32 m).
model: lidar
params:
  table: vlp16
  azimuth_step_deg: 0.2
  offset_m: [0.0, -0.08, -0.27]
  range_min_m: 0.09
  range_max_m: 100.0
  range_noise_m: 0.015
  power_min: 1.0e-4
