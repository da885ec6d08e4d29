# street: urban street for a KITTI-like car rig (camera + Velodyne). Generator: scenes/street.py.
# Units: metres, degrees where the key says _deg.
generator: street
width: 1216           # camera 0 (RGB) resolution; K below is scaled to it
height: 352
camera:
  # KITTI rectified colour camera, depth-completion crop 1216x352.
  intrinsics: {fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1216, height: 352}
  focal_jitter: 0.01
  principal_jitter_px: 3.0
  height: [1.63, 1.67]        # camera above the road (KITTI: 1.65 m)
  pitch_deg: 1.5              # uniform +- (positive looks down)
  yaw_deg: 2.0                # uniform +- relative to the street axis
  roll_deg: 0.5
  near: 0.1
  far: 250.0                  # ground truth beyond 80 m is kept; sensors cap their own range
  lidar_height: [1.71, 1.75]  # Velodyne HDL-64E above the road (KITTI: 1.73 m)
  lidar_behind: 0.27          # Velodyne this far behind the camera along the driving direction
street:
  length: [100.0, 180.0]      # road ahead of the camera up to the closing row of buildings
  lane_width: [3.0, 3.75]
  sidewalk_width: [2.0, 4.5]
  curb_height: [0.1, 0.16]
  building_width: [8.0, 25.0]
  building_height: [6.0, 25.0]
  parked_probability: 0.7     # chance that a parking slot holds a car
  tree_spacing: 12.0          # mean spacing (m) on a side with trees
  pole_spacing: 25.0
  window_range: 60.0          # facades farther than this from the camera get no window boxes
  ribbon_window_probability: 0.4   # buildings with one glazing band per floor instead of single windows
oncoming_cars: [0, 3]
# Pool bound per object family (renderers preallocate from Scene.max_shapes):
# boxes 5 + 3*max_cars + 2*max_poles + 2*max_buildings + max_windows, cylinders 4*max_cars +
# max_poles + max_trees, spheres 2*max_trees, rectangles 1 + max_markings. Objects beyond a cap are
# not generated.
max_cars: 30
max_trees: 24
max_poles: 16
max_buildings: 30
max_windows: 150
max_markings: 24
lights:
  sun_elevation_deg: [15.0, 70.0]
  sun_irradiance: [3.0, 6.0]      # W/m^2 per channel, along the sun direction
  sky_radiance: [0.4, 1.0]        # constant environment (bluish)
  # In the ToF bands (scenes/nir_light.py; docs/tof.md "Ambient light" gives the spectra and sources):
  # [850 nm, 940 nm] per unit of the drawn visible luminance (the sun: W/(m^2 nm); the sky: W/(m^2 sr nm)).
  nir:
    sun: [0.16, 0.07]               # clear-sky direct sun: ~0.95 / 0.4 W/(m^2 nm) at irradiance 6 (ASTM G173)
    sky: [0.03, 0.013]              # clear-sky diffuse light: ~0.02 / 0.008 W/(m^2 sr nm) at its middle
