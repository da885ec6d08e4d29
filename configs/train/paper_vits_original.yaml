# The Any2Full paper's own training recipe on a ViT-S backbone (§3.3 "Training Data" and "Implementation
# Details"): 60 K Hypersim + 10 K Virtual KITTI 2 + 15 K TartanAir images, mixed in those proportions
# (source weights 60 : 10 : 15 per draw), frozen DA-v2 + trainable SAPE, Adam lr 5e-5, 10 K warm-up steps
# then cosine, 224 K steps, batch 16, the four losses at 0.5. Sources are addressed KIND:PATH
# (trainer.data.readers; layouts and depth ranges in docs/benchmarks.md): put the unpacked datasets at
# data/hypersim (Hypersim scenes ai_VVV_NNN/), data/vkitti2 (vkitti_2.0.3_{rgb,depth,textgt}/) and
# data/tartanair (<ENV>/{Easy,Hard}/P000/...). The paper samples fixed 10 K / 15 K subsets; here every frame
# of VKITTI2 / TartanAir is eligible and the weights keep the paper's 60 : 10 : 15 balance.
# Multi-GPU: torchrun --nproc_per_node=4 -m trainer.cli fit --config configs/train/paper_vits_original.yaml
out_dir: runs/paper_vits_original
seed: 0
device: auto
amp: bf16
deterministic: false
model:
  encoder: vits
  mode: fixed
  input_size: 518
  backbone_weights: checkpoints/depth_anything_v2_vits.pth
data:
  sources:
    - {path: "hypersim:data/hypersim", name: hypersim, weight: 60}
    - {path: "vkitti2:data/vkitti2", name: vkitti2, weight: 10}
    - {path: "tartanair:data/tartanair", name: tartanair, weight: 15}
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
