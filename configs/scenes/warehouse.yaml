# warehouse: the same picking cell with ordinary packages: the common case, where black
# high-absorption items are ~0.5 % of the flow (paper, Supp. "Real-World Industrial Deployment").
# Generator: scenes/warehouse.py. Units: metres, degrees where the key says _deg.
generator: warehouse
width: 640            # camera 0 (RGB) resolution; K below is scaled to it
height: 480
camera:
  # Reference pinhole at 640x480: 70 deg horizontal FoV (Vzense DS77C Pro ToF, approx.), square pixels.
  intrinsics: {fx: 457.0, fy: 457.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
  focal_jitter: 0.02          # relative, uniform +-
  principal_jitter_px: 4.0    # reference pixels, uniform +-
  height: [1.2, 2.5]          # camera above the support's top surface (m)
  xy_jitter: 0.08             # camera offset from the support centre (m), uniform +-
  tilt_deg: 2.0               # deviation from straight down about each image axis, uniform +-
  yaw_jitter_deg: 4.0         # around a multiple of 90 deg (mount aligned with the conveyor)
  near: 0.05
  far: 12.0
  tof_baseline: [0.02, 0.05]  # ToF optical centre offset from the RGB camera along its x axis (m)
support:
  weights: {conveyor: 0.5, pallet: 0.3, tote: 0.2}
  conveyor_width: [0.6, 1.0]
  conveyor_height: [0.7, 0.9]   # belt top above the floor
  tote_length: [0.55, 0.8]
  tote_width: [0.38, 0.6]
  tote_depth: [0.2, 0.35]
packages:
  count: [3, 30]              # drawn per scene; packages that do not fit are skipped
  black_fraction: 0.005       # ~0.5 % black packages
  bag_fraction: 0.35          # share of deformed poly bags among small/medium parcels (large ones are boxes)
  class_weights: {small: 0.35, medium: 0.5, large: 0.15}   # smallest edge <10 cm / 10-30 cm / >30 cm
  label_probability: 0.85
  tape_probability: 0.8
  stack_probability: 0.4     # chance that a package may rest on another one
  max_pile_height: 0.7        # no package top above this height over the support (m)
# Pool bound (renderers preallocate from it): at most this many packages, hence at most
# 20 + max_packages boxes, 3 + 2*max_packages + max_packages//4 rectangles (floor, markings, labels,
# tape), 2*max_packages meshes (bags + bag labels)
# of <= 194 vertices / 384 faces each, no cylinders or spheres. See Scene.max_shapes.
max_packages: 30
# Your own packages (README "your own assets"): folders of OBJ/PLY/STL/GLB meshes, each with an
# assets.yaml (class, material, units); `weight` = share of packages drawn from them when folders are
# given (the rest stay procedural boxes and bags); `materials` = user material YAML files.
assets:
  folders: []
  weight: 0.5
  materials: []
lights:
  panels: [2, 4]                  # overhead LED panels (area lights, facing down)
  panel_radiance: [8.0, 20.0]     # W/(m^2 sr) per channel
  ceiling_clearance: [0.8, 2.0]   # panels this far above the highest possible camera position (m)
  ambient: [0.03, 0.1]            # constant environment radiance (hall bounce light)
  # In the ToF bands (scenes/nir_light.py; docs/tof.md "Ambient light" gives the spectra and sources):
  # spectral radiance at [850 nm, 940 nm], W/(m^2 sr nm), per unit of the light's drawn visible radiance.
  nir:
    panels: [0.0, 0.0]            # white LED panels (blue die + phosphor): no emission above ~780 nm
    ambient: [0.04, 0.02]         # hall light with daylight from skylights and doors: ~0.003 / 0.0013
