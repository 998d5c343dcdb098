# The embedded default: GP² on procedural synthetic scenes (no download), sized for a laptop CPU.
# Simple rooms (indoor, 0-2 objects, 55-70 deg FOV) at 64x64, small_lrn, 1500 steps x 12 per run.
# Training data: each scene is served as UTS (depth x unknown scale, ~20 %) or UTSS (disparity
# a/d + b with unknown a, b, ~80 %). After training, a UTSS-only model is trained the same way
# (only the loss changes) and both are scored scale-only on 100 held-out scenes: the UTSS-only
# model never learns the disparity shift, so its depth up to scale is worse (README: figures).
# Harder, more varied scenes need far more steps than a CPU demo has (docs/results.md).
#   python scripts/train.py --config demo_synthetic
_base_: [base/default.yaml, base/lrn_recipe.yaml]
model:
  name: small_lrn
data:
  roots: {synthetic: null}        # rendered procedurally, nothing on disk
  train:
    - name: synthetic
      options:
        num: 2000
        size: [64, 64]
        seed: 0
        kinds: [indoor]
        preset: simple
        uts_ratio: 0.2
        geometry: false
  crop_size: [64, 64]
  num_workers: 1                  # renders the next batch while the main process trains
  transform: {scale_jitter: [1.0, 1.0]}
train:
  max_steps: 1500
  batch_size: 12
  num_threads: 1                  # one core trains, one renders; oversubscribing 2 cores is slower
  run_dir: runs/demo_synthetic
  log_every: 25
  image_every: 500
  save_every: 500
  keep_last: 1
eval:
  short_side: 64
  sets:
    - name: synthetic
      split: test
      protocol: synthetic
      options:
        num: 100
        size: [64, 64]
        seed: 0
        kinds: [indoor]
        preset: simple
demo:
  compare: [utss_only]
