# The recipe bare `trainer fit` uses on a machine without CUDA (trainer/training/defaults.py): the tiny
# "vitt" encoder (DINOv2 layout, 64 wide, 4 blocks) with its DPT head and the SAPE, all trained: no
# pretrained tiny encoder exists, and a frozen random backbone freezes noise. 224-pixel input, so a
# 30-cm package top spans ~3 patches, not 1-2 as at 126. Chosen by measurement: docs/cpu_recipe.md.
# Time: 0.77 s/step measured on 2 idle cores (1 training thread + 1 loader worker), 2400 steps 31 min on the
# README main job (docs/cpu_recipe.md); the plan line budgets 1.2 s/step, ~48 min (the plan
# line says it; a machine shared with other jobs is slower, the progress bar's ETA says by how much);
# 2.1 passes over a 5000-frame render.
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
  input_size: 224          # 480x640 frames run at 224x308 (16 x 22 patches)
  backbone_weights: null   # no tiny DA-v2 weights exist: a random backbone, so it trains with the SAPE
  train_backbone: true     # encoder + DPT head train too (the paper recipes freeze them on DA-v2's weights)
data:
  discover: data       # every dataset under data/, weight 1 each
  crop: [224, 294]     # 16 x 21 patches: the whole frame, downscaled, at scale 1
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
  steps: 2400          # 31 min measured on 2 idle cores, ~48 min budgeted (defaults.CPU_STEP_S; docs/cpu_recipe.md)
  warmup_steps: 120
  schedule: cosine
  min_lr_ratio: 0.05
  batch_size: 4
  grad_accum: 1
  clip_grad_norm: 1.0
loss: {ssi: 0.5, gm: 0.5, anchor: 0.5, rssim: 0.5}
checkpoint:
  every: 200
  keep_last: 2
log:
  every: 25
  image_every: 400
  tensorboard: true
  progress: true
val:
  every: 400
  max_samples: 16
  patterns: [paper]
