# The embedded default: GP² on procedural synthetic scenes (no download), sized for a laptop CPU
# (64x64 scenes, small_lrn, 400 steps x 16 per run).
# Training data: each scene is served as UTS (depth x unknown scale, ~20 %) or UTSS (disparity
# a/d + b with unknown a, b, ~80 %). After training, a UTSS-only model is trained the same way
# (only the loss changes) and both are scored scale-only on held-out test scenes. The paper
# predicts GP² lower (the 20 % UTS part fixes the disparity shift); at this ~2 x 400-step CPU
# budget both models are still structure-limited and score alike (README has the figures).
#   python scripts/train.py --config demo_synthetic
_base_: [base/default.yaml, base/lrn_recipe.yaml]
model:
  name: small_lrn
data:
  roots: {synthetic: null}        # rendered procedurally, nothing on disk
  train:
    - name: synthetic
      options: {num: 8000, size: [64, 64], seed: 0, uts_ratio: 0.2, geometry: false}
  crop_size: [64, 64]
  num_workers: 1                  # renders the next batch while the main process trains
  transform: {scale_jitter: [1.0, 1.0]}
train:
  max_steps: 400                 # x 16 = 6400 scenes; ~6-7 min for both runs on 2 busy cores
  batch_size: 16
  num_threads: 1                  # one core trains, one renders; oversubscribing 2 cores is slower
  run_dir: runs/demo_synthetic
  log_every: 10
  image_every: 100
  save_every: 100
  keep_last: 1
eval:
  short_side: 64
  sets:
    - name: synthetic
      split: test
      protocol: synthetic
      options: {num: 100, size: [64, 64], seed: 0}
demo:
  compare: [utss_only]
