description: >
  Velodyne HDL-32E: 32 rings +10.67 .. -30.67 deg in 1.333 deg steps (BlenSor table), 0.16 deg
  azimuth step at 10 Hz (~695 k points/s; datasheet, unverified), 1-100 m, sigma 1 cm per return.
model: lidar
params:
  table: hdl32e
  azimuth_step_deg: 0.16
  offset_m: [0.0, -0.08, -0.27]
  range_min_m: 1.0
  range_max_m: 100.0
  range_noise_m: 0.01
  power_min: 7.0e-5
