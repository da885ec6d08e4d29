# Scene-config overrides for the tiny_cpu training data (datagen render --config): a 224x168 camera,
# so a 126x168 crop sees the whole picking cell after the lower-bound resize (K scales with the size).
#   datagen render --scene warehouse_black --n 320 --config configs/train/tiny_cpu_render.yaml   # data/warehouse_black
width: 224
height: 168
