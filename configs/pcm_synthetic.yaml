# Train the LeReS point-cloud module (focal and shift recovery, docs/design.md §5) on procedural
# scenes whose depth and intrinsics are exact (horizontal field of view 40-100°, indoor and
# outdoor), on one CPU core (docs/results.md §5: 4000 steps x 8 clouds).
# Each step unprojects the TRUE depth of a batch with a perturbed focal (f x alpha) after a
# perturbed shift (Delta in [-0.25, 0.8] in the official normalised units), both drawn per
# sample as LeReS does; the PCM regresses alpha and Delta (L1; alpha's in log space, where an
# error costs the same relative focal error at every field of view: chosen on the val split).
# alpha in [0.5, 2.2], wider than the official [0.6, 1.25]: the chain starts from a 60° guess,
# and the scenes' 40-100° need alpha = f60 / f from 0.63 up to tan 50° / tan 30° = 2.06, which
# the official range cannot reach (docs/results.md §5 measures both).
# Points carry their surface normals (normals: true), read off the map's grid: a wrong focal
# shears the angles between surfaces, which 512 scattered points alone barely show.
# 64x64 scenes (4096 pixels, 512 sampled per cloud): the clouds keep the walls, floors and
# objects whose angles the focal and the shift bend, at 1/50 of the official 448² resolution.
#   python scripts/train.py --config pcm_synthetic
#   python scripts/eval_pcm.py --run final=runs/pcm_synthetic/last.pt   # docs/results/pcm.json
# (scored on the sealed test split pcm_scenes of docs/results/sealed_splits.json)
# To add a UTS dataset's depth with its intrinsics (any adapter whose samples carry them), list
# it beside the synthetic scenes with its root, as configs/pcm_nyu_raw.yaml does (NYU raw).
_base_: [base/default.yaml]
task:
  name: pcm
  options:
    shift_range: [-0.25, 0.8]     # LeReS's range (the default of pcm_training_pair)
    scale_range: [0.5, 2.2]       # LeReS's is [0.6, 1.25]: see the header
model:
  name: pcm
  channels_last: false
  options: {num_points: 512, width: 16, grid: 16, sampling: pixels, normals: true}
loss:
  name: pcm
  options: {focal_space: log}   # the paper's is linear
data:
  roots: {synthetic: null}        # rendered procedurally, nothing on disk
  train:
    - name: synthetic
      options:
        num: 1000
        size: [64, 64]
        seed: 0
        geometry: false
        cache: true               # each scene rendered once, then reused
  crop_size: [64, 64]
  hflip: 0.5                      # a mirrored scene has the same focal and shift
  num_workers: 0
  transform: {scale_jitter: [1.0, 1.0], color_jitter: 0.0}
optim:
  name: adamw
  lr: 2.0e-3
  weight_decay: 1.0e-4
  grad_clip: 1.0
  scheduler: cosine
  warmup_steps: 50
  min_lr_ratio: 0.05
train:
  max_steps: 4000
  batch_size: 8
  num_threads: 1
  run_dir: runs/pcm_synthetic
  log_every: 50
  image_every: 0
  save_every: 500
  keep_last: 1
eval:
  every: 0                        # validated once, after the last step
  best_metric: pcm/focal_rel_err
  batch_size: 16
  sets:
    - name: synthetic
      split: val                  # development scenes; the claims are scored on the sealed test
      protocol: synthetic         # unused by the pcm task, which scores focal and shift
      max_samples: 100
      options: {num: 100, size: [64, 64], seed: 0, geometry: false}
