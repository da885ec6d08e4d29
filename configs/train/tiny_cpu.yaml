# A tiny SAPE on the tiny "vitt" encoder that trains in minutes on a laptop CPU: the recipe bare
# `trainer fit` uses on a machine without CUDA (trainer/training/defaults.py).
# Data: every dataset under data/ (what `datagen render --scene NAME` writes to data/NAME), e.g.
#   datagen render --scene warehouse_black --n 320 --config configs/train/tiny_cpu_render.yaml
# (224x168 frames render fast; full-size frames work too: the crop sees the whole, downscaled frame).
# Held-out 10 % by sample id for validation / `trainer eval --split val`.
out_dir: runs/tiny_cpu
seed: 0
device: cpu
amp: none
deterministic: true
model:
  encoder: vitt
  mode: fixed          # explicit validity mask, scatter resize, deterministic alignment (trainer/model/any2full.py)
  input_size: 126
  backbone_weights: null   # no tiny DA-v2 weights exist: a random backbone, so it trains with the SAPE
  train_backbone: true
data:
  discover: data       # every dataset under data/, weight 1 each
  crop: [126, 168]     # 9 x 12 patches
  raw_input: paper     # 50 % random(100~2000) points, 50 % hole masks, per sample
  val_fraction: 0.1
  shuffle_buffer: 64
  num_workers: 1
  augment:
    hflip: true
    scale_min: 1.0
    scale_max: 1.3
    color_jitter: 0.2
    hue_jitter: 0.02
optim:
  lr: 1.0e-3
  betas: [0.9, 0.999]
  steps: 400           # ~15 min on 2 shared cores here (0.2 s/step on an idle machine)
  warmup_steps: 40
  schedule: cosine
  min_lr_ratio: 0.05
  batch_size: 4
  grad_accum: 1
  clip_grad_norm: 1.0
loss: {ssi: 0.5, gm: 0.5, anchor: 0.5, rssim: 0.5}
checkpoint:
  every: 100
  keep_last: 2
log:
  every: 10
  image_every: 100
  tensorboard: true
  progress: true
val:
  every: 100
  max_samples: 16
  patterns: [paper]
