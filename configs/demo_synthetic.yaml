# The embedded default: GP² against UTSS-only and a UTS-only reference on procedural rooms (no
# download), on a 2-core CPU. A regime where the model learns room structure within minutes
# (docs/results.md, "the frontier"): unet_small (0.88 M, ReLU decoder, full-resolution skip) at
# 32x32, 10 000 simple indoor scenes rendered once into memory, 2500 steps x 12 (the default
# ablation's budget, so its seed spread applies), AdamW 3e-3, warm-up + cosine.
# Each scene is served as UTS (depth x unknown scale, 20 %) or UTSS (disparity a/d + b with
# unknown a, b, 80 %). The UTSS-only baseline trains the same way (only the loss changes); the
# UTS-only reference trains on the same scenes all served as UTS (the ablation's uts_only_r1).
# The three train side by side on the two cores; each is validated on 100 val rooms at the
# end, then scored on the 100 rooms of the sealed test split, where the checks are made.
#   python scripts/train.py --config demo_synthetic
_base_: [base/default.yaml]
model:
  name: unet_small
  pretrained: none       # trained from scratch on purpose: unet_small has no pretrained encoder
data:
  roots: {synthetic: null}        # rendered procedurally, nothing on disk
  train:
    - name: synthetic
      options:
        num: 10000
        size: [32, 32]
        seed: 0
        kinds: [indoor]
        preset: simple
        uts_ratio: 0.2
        geometry: false
        cache: true               # each scene rendered once, then served from memory
  crop_size: [32, 32]
  hflip: 0.5
  num_workers: 0                  # the two runs use the two cores; rendering is cached
  transform: {scale_jitter: [1.0, 1.0], color_jitter: 0.0}
optim:
  name: adamw
  lr: 3.0e-3
  weight_decay: 1.0e-4
  grad_clip: 1.0
  scheduler: cosine
  warmup_steps: 250
  warmup_start: 0.04
  min_lr_ratio: 0.0
train:
  max_steps: 2500
  batch_size: 12
  num_threads: 1
  run_dir: runs/demo_synthetic
  log_every: 100
  image_every: 3500
  save_every: 3500
  keep_last: 1
eval:
  short_side: 32
  sets:                           # in-training validation: split val (development scenes)
    - name: synthetic
      split: val
      protocol: synthetic
      options:
        num: 100
        size: [32, 32]
        seed: 1
        kinds: [indoor]
        preset: simple
demo:
  compare: [utss_only]
  reference: uts_only             # the same scenes, every one served as UTS
  parallel: true                  # the three runs at once on the two cores
  test: rooms_indoor              # the sealed test split (docs/results/sealed_splits.json)
  max_scale_delta1_err: 0.08      # the absolute targets, checked as PASS/FAIL lines
  max_scale_shift_delta1_err: 0.05
  max_shift_cost_ratio_to_reference: 1.25
  min_shift_cost_ratio: 4.0
  seed_spread: docs/results/ablation.json   # the default ablation (same recipe, same test split)
  seed_cells: {gp2: gp2_r0.2, utss_only: utss_only, uts_only: uts_only_r1}
