# Scene-config overrides for `datagen render --scene warehouse --config configs/assets/example_skus.yaml`:
# 60 % of the packages are the SKUs of configs/assets/example_skus/ (paths relative to the current folder).
assets:
  folders: [configs/assets/example_skus]
  weight: 0.6
  materials: [configs/assets/example_materials.yaml]
