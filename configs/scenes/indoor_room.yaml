# indoor_room: a furnished room built from primitives (NYUv2 / iBims-like indoor depth).
# Generator: scenes/indoor.py. Units: metres, degrees where the key says _deg.
generator: indoor_room
width: 640            # camera 0 (RGB) resolution; K below is scaled to it
height: 480
camera:
  # NYU Depth v2 Kinect colour intrinsics at 640x480 (the values used with the NYUv2 toolbox).
  intrinsics: {fx: 518.86, fy: 519.47, cx: 325.58, cy: 253.74, width: 640, height: 480}
  focal_jitter: 0.04
  principal_jitter_px: 6.0
  height: [1.0, 1.8]          # above the floor
  pitch_deg: [-5.0, 25.0]     # positive looks down
  roll_deg: 3.0               # uniform +-
  yaw_jitter_deg: 50.0        # around the direction to the room centre
  near: 0.05
  far: 30.0
room:
  width: [3.0, 6.0]
  depth: [3.0, 7.0]
  height: [2.4, 3.0]
  window_probability: 0.85
  window_width: [0.8, 1.8]
  window_height: [0.9, 1.4]
furniture:                    # counts drawn uniformly in [lo, hi]; pieces that do not fit are skipped
  tables: [1, 2]
  chairs_per_table: [0, 4]
  table_items: [0, 4]
  shelves: [1, 3]
  shelf_levels: [2, 5]
  items_per_level: [1, 6]
  sofas: [0, 1]
  floor_lamps: [0, 2]
  pictures: [1, 4]
  rug_probability: 0.5
  max_items: 40               # small objects (books, jars, balls, boxes) per room, all shelves/tables together
# Pool bound: the [lo, hi] upper ends above and max_items bound the shape count per kind (see
# Scene.max_shapes); lower them to shrink a renderer's fixed pools.
# Your own furniture (README "your own assets"): folders of OBJ/PLY/STL/GLB meshes, each with an
# assets.yaml (class, material, units); `count` pieces per room are drawn from them when folders are
# given; `materials` = user material YAML files.
assets:
  folders: []
  count: [1, 3]
  materials: []
lights:
  ceiling_lamps: [1, 3]           # area emitters under white fixtures
  lamp_radiance: [6.0, 18.0]      # W/(m^2 sr) per channel
  window_radiance: [4.0, 15.0]    # sky seen through the window
  floor_lamp_intensity: [1.0, 4.0]   # on-axis intensity of the diffuser under each shade, W/sr
  # A sun shining in through the window (scenes/indoor.py `_sun`): off by default; set sun_probability
  # (e.g. 1.0) for sunlit rooms, whose ToF loses the sun patch (docs/tof.md "Ambient light").
  sun_probability: 0.0
  sun_elevation_deg: [15.0, 55.0]
  sun_azimuth_deg: [-50.0, 50.0]      # off the window wall's normal
  sun_irradiance: [80.0, 160.0]       # visible, W/m^2 per channel in this scene's units (~15 x the sky's radiance)
  # In the ToF bands (scenes/nir_light.py; docs/tof.md "Ambient light" gives the spectra and sources):
  # [850 nm, 940 nm] per unit of the light's drawn visible luminance, W/(m^2 sr nm) (the sun: W/(m^2 nm)).
  nir:
    ceiling_lamps: [0.0, 0.0]         # LED panels: no emission above ~780 nm
    window: [0.0022, 0.0010]          # clear sky through glass: ~0.02 / 0.01 at the middle of window_radiance
    floor_lamps: [0.00055, 0.0006]    # incandescent (2700 K) bulbs behind the diffuser (Planck's law)
    sun: [0.0065, 0.0029]             # direct sun through glass: ~0.9 / 0.4 W/(m^2 nm) at 140 (ASTM G173)
