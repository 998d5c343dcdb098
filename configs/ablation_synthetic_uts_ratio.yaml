# The base of scripts/ablation_uts_ratio.py (the paper's UTS-ratio ablation on synthetic scenes).
# The script fills data.train, loss.name, model.name, crop size, seed, warm-up and the step
# budget per run; everything else is the demo's recipe (configs/demo_synthetic.yaml, chosen by
# the measured frontier in docs/results.md) and is shared by every run of the ablation.
_base_: [base/default.yaml]
model:
  name: unet_small
  pretrained: none       # trained from scratch on purpose: unet_small has no pretrained encoder
data:
  roots: {synthetic: null}
  train:
    - name: synthetic            # placeholder, replaced per run
      options: {num: 16, size: [32, 32]}
  crop_size: [32, 32]
  hflip: 0.5
  num_workers: 0
  transform: {scale_jitter: [1.0, 1.0], color_jitter: 0.0}
optim:
  name: adamw
  lr: 3.0e-3
  weight_decay: 1.0e-4
  grad_clip: 1.0
  scheduler: cosine
  warmup_steps: 500              # replaced per run: a tenth of the steps
  warmup_start: 0.04
  min_lr_ratio: 0.0
train:
  max_steps: 5000
  batch_size: 12
  num_threads: 1
  run_dir: runs/ablation_uts_ratio
  log_every: 100
  image_every: 0
  save_every: 1000
  keep_last: 0
  progress: false
eval:
  short_side: 32
