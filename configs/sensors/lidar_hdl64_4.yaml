description: >
  4-line input from the HDL-64E: every 16th ring. Elevation table +2.0 .. -24.9 deg in two blocks (sensors.lidar); 0.1728 deg azimuth step at
  10 Hz (BlenSor default; ~1.3 M points/s); 0.9-120 m; sigma 1 cm per return (+/-2 cm spec);
  detection threshold from the HDL-64E range-vs-reflectance figures (50 m at rho 0.1, 120 m at
  rho 0.8). Mounted 8 cm above and 27 cm behind camera 0 (KITTI Tr_velo_to_cam) unless
  frame.rig["lidar"] is set. ring_offset 0 keeps rings 0, k, 2k, ... (set -1 for a random offset).
model: lidar
params:
  table: hdl64e
  ring_step: 16
  ring_offset: 0
  azimuth_step_deg: 0.1728
  azimuth_phase_random: true
  offset_m: [0.0, -0.08, -0.27]
  range_min_m: 0.9
  range_max_m: 120.0
  range_noise_m: 0.01
  laser_bias_m: 0.0
  power_min: 5.0e-5
  detect_softness: 0.3
  dropout: 0.0
