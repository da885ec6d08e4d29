# The recipe a warehouse user starts from: fine-tune the SAPE on what a ToF camera over packages
# sees (black packages absorb the NIR and come out as holes; paper §4, Logistic-Black).
#   datagen render --scene warehouse_black --n 5000        # data/warehouse_black: raw_tof_ds77c, raw_mixed_ds77c
#   trainer fit --config configs/train/warehouse_tof.yaml --init-weights Any2Full_vits.pth
# Starts from the released Any2Full ViT-S weights when --init-weights (or model.init_weights) names
# them, else from the DA-v2 ViT-S backbone alone (model.backbone_weights) with a fresh SAPE.
# Input: the baked ToF and Mixed columns (the renderer-side sensor models, full scene geometry),
# mixed with the paper recipe so the model keeps its any-pattern robustness; Hypersim-style data
# (data/hypersim, optional) keeps indoor scale priors. Validation: the held-out 5 % of the
# warehouse shards under their own ToF and Mixed columns, plus Hole.
out_dir: runs/warehouse_tof
seed: 0
device: auto
amp: bf16
deterministic: false
model:
  encoder: vits
  mode: fixed
  input_size: 518
  backbone_weights: checkpoints/depth_anything_v2_vits.pth
  init_weights: null          # or checkpoints/Any2Full_vits.pth (the release) / --init-weights
data:
  sources:
    - path: data/warehouse_black
      kind: shards
      name: warehouse_black
      weight: 0.8
      raw_input: "0.35*column(raw_tof_ds77c) + 0.35*column(raw_mixed_ds77c) + 0.3*paper"
    - {path: data/hypersim, kind: hypersim, name: hypersim, weight: 0.2, raw_input: paper, optional: true}
  crop: [476, 630]            # the largest multiple-of-14 crop of a 640x480 frame
  val_fraction: 0.05
  shuffle_buffer: 256
  num_workers: 4
  augment: {hflip: true, scale_min: 1.0, scale_max: 1.3, color_jitter: 0.2, hue_jitter: 0.02}
optim:
  lr: 5.0e-5                  # the paper's SAPE learning rate
  betas: [0.9, 0.999]
  weight_decay: 0.0
  steps: 20000                # a fine-tune: ~1/10 of the paper's 224 K steps
  warmup_steps: 1000
  schedule: cosine
  min_lr_ratio: 0.0
  batch_size: 8
  grad_accum: 1
  clip_grad_norm: 1.0
loss: {ssi: 0.5, gm: 0.5, anchor: 0.5, rssim: 0.5}
checkpoint: {every: 1000, keep_last: 3}
log: {every: 50, image_every: 1000, tensorboard: true, progress: true}
val:
  every: 1000
  max_samples: 200
  patterns: ["column:raw_tof_ds77c", "column:raw_mixed_ds77c", holes]
