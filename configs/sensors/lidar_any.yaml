description: >
  A LiDAR family: every sample draws its own scanner, 64, 32, 16, 8 or 4 lines over the elevation
  span of a Velodyne HDL-64E (26.9 deg), HDL-32E (41.3 deg) or VLP-16 (30 deg) table (the line
  counts of the paper's Sparse-LiDAR columns, and the tables of sensors.lidar), an azimuth step
  from the HDL-64E's 0.08 deg at 5 Hz to 0.4 deg (VLP-16 at 20 Hz), 0-20 % dropped returns and a
  range noise of 0.5-3 cm per return (the +/-2-3 cm of the Velodyne datasheets). Mounted as
  lidar_hdl64 unless the scene's rig["lidar"] places it. docs/sensors.md gives the sources.
model: lidar
params:
  table,ring_step:
    choice:
      - [hdl64e, 1]     # 64 lines
      - [hdl32e, 1]     # 32
      - [hdl64e, 2]     # 32
      - [vlp16, 1]      # 16
      - [hdl64e, 4]     # 16
      - [hdl32e, 4]     # 8
      - [hdl64e, 8]     # 8
      - [vlp16, 4]      # 4
      - [hdl64e, 16]    # 4
  ring_offset: -1
  azimuth_step_deg: {uniform: [0.08, 0.4]}
  azimuth_phase_random: true
  offset_m: [0.0, -0.08, -0.27]
  range_min_m: 0.9
  range_max_m: 120.0
  range_noise_m: {uniform: [0.005, 0.03]}
  laser_bias_m: 0.0
  power_min: 5.0e-5
  detect_softness: 0.3
  dropout: {uniform: [0.0, 0.2]}
