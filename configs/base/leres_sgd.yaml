# The LeReS training scheme as the paper reports it: SGD, batch 40, lr 0.02, decay 0.1, 448², hflip 0.5.
# (The public LeReS script differs: lr 0.001, 16 x 4 GPUs, x0.1 at epochs 10/25/40 of 50, wd 5e-4,
# clip 10; see docs/design.md §10.) Milestones are those epochs as fractions of max_steps.
optim:
  name: sgd
  lr: 0.02
  momentum: 0.9
  weight_decay: 5.0e-4
  grad_clip: 10.0
  scheduler: multistep
  decay: 0.1
  milestones: [80000, 200000, 320000]
  warmup_steps: 500
  warmup_start: 0.333
train:
  batch_size: 40
data:
  crop_size: [448, 448]
  hflip: 0.5
