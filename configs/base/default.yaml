# Defaults shared by every experiment; each experiment file lists the bases it builds on.
train:
  max_steps: 400000        # 40 epochs x 10 000 steps (GP² §4)
  run_dir: runs/default
  batch_size: 24
  seed: 0
  device: auto
  precision: fp32
  log_every: 50
  image_every: 2000
  save_every: 5000
  keep_last: 3
  resume: auto
  max_consecutive_nonfinite: 20
loss:
  name: gp2                # 1[UTS] * L_UTS + L_UTSS per sample (docs/design.md §3)
data:
  train: []
  crop_size: [384, 384]
  hflip: 0.5
  num_workers: 8
  on_error: skip
  max_skip_fraction: 0.01
