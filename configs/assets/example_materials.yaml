# User materials merged over scenes/materials.py (README "your own assets"); an entry with a built-in
# name replaces it. Linear-RGB albedo (one colour or a palette), NIR reflectance at the ToF / LiDAR
# wavelength, GGX roughness, principled metallic, an optional procedural texture and the source.
tote_plastic:              # replaces the built-in entry: our totes are all grey PP
  albedo: [[0.30, 0.31, 0.33], [0.22, 0.23, 0.25]]
  brightness: [0.9, 1.1]
  nir: [0.35, 0.5]
  roughness: [0.4, 0.6]
  texture: {kind: noise, scale: [0.01, 0.03], contrast: [0.05, 0.1]}
  note: "grey PP tote (site survey); NIR range as the built-in tote_plastic without the black totes (unverified)"
