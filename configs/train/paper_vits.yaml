# The Any2Full paper's recipe (§3.3 "Implementation Details", Supp. "Loss Definition") on a ViT-S backbone:
# frozen DA-v2 (initialized from the released relative-depth model) + trainable SAPE, Adam lr 5e-5,
# 10 K warm-up steps then cosine, 224 K steps, batch 16, the four losses at 0.5.
# The paper trains on 60 K Hypersim + 10 K VKITTI2 + 15 K TartanAir; here rendered shards stand in for
# the outdoor / mixed sets next to Hypersim-style data, with weights in the same proportions.
# Multi-GPU: torchrun --nproc_per_node=4 -m trainer.cli fit --config configs/train/paper_vits.yaml
# (batch_size is global; on one GPU add --set optim.grad_accum=4 if 16 crops do not fit).
out_dir: runs/paper_vits
seed: 0
device: auto
amp: bf16
deterministic: false
# torch.compile of the training forward: off until a GPU run shows a gain (README "On a GPU"); with it on,
# --resume continues at the same step and state but not bit for bit
compile: false
model:
  encoder: vits
  mode: fixed
  input_size: 518
  backbone_weights: checkpoints/depth_anything_v2_vits.pth
data:
  sources:
    # datagen's default output folders (`datagen render --scene NAME` writes data/NAME)
    - {path: data/hypersim, kind: hypersim, name: hypersim, weight: 0.60}
    - {path: data/street, kind: shards, name: street, weight: 0.10}
    - {path: data/indoor_room, kind: shards, name: indoor_room, weight: 0.15}
    - {path: data/warehouse_black, kind: shards, name: warehouse_black, weight: 0.15}
  crop: [518, 518]          # DA-v2's training crop (37 x 37 patches)
  raw_input: paper          # per sample: random(100~2000) points or hole masks, 50 / 50
  val_fraction: 0.02
  shuffle_buffer: 512
  num_workers: 8
  augment: {hflip: true, scale_min: 1.0, scale_max: 1.5, color_jitter: 0.2, hue_jitter: 0.02}
optim:
  lr: 5.0e-5
  betas: [0.9, 0.999]
  weight_decay: 0.0
  steps: 224000
  warmup_steps: 10000
  schedule: cosine
  min_lr_ratio: 0.0
  batch_size: 16
  grad_accum: 1
  clip_grad_norm: 1.0
loss: {ssi: 0.5, gm: 0.5, anchor: 0.5, rssim: 0.5}
checkpoint: {every: 5000, keep_last: 3}
log: {every: 50, image_every: 2000, tensorboard: true, progress: true}
val:
  every: 5000
  max_samples: 200
  patterns: [holes, range_20_80, random_500]
