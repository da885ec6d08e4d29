# Example asset folder (README "your own assets"): three SKUs of a warehouse cell.
units: mm                   # default for the files below; sku_printed.glb overrides it
materials:
  sku_black_sleeve:
    albedo: [0.025, 0.025, 0.03]
    nir: [0.03, 0.06]
    roughness: [0.3, 0.5]
    note: "carbon-black LDPE sleeve; same range as black_poly_mailer in scenes/materials.py"
assets:
  - file: sku_box.obj
    semantic: box_package
    material: brown_cardboard     # a built-in material
    stackable: true
    weight: 2.0
  - file: sku_tube.stl
    semantic: box_package
    material: sku_black_sleeve    # the user material above
    size_limits: [0.05, 0.5]
  - file: sku_printed.glb         # RGB from its embedded texture; NIR / roughness from the material
    semantic: box_package
    material: white_cardboard
    units: m
