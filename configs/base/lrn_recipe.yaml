# The GP² recipe for the Light-Weight-RefineNet models: RAdam + Lookahead, lr 1e-3, batch 24, 384².
optim:
  name: lookahead_radam
  lr: 1.0e-3
  weight_decay: 0.0
  grad_clip: 1.0
  scheduler: constant
train:
  batch_size: 24
data:
  crop_size: [384, 384]
