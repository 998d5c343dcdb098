# Baseline: the LeReS network trained with L_UTS on DIML Indoor + MegaDepth, SGD scheme.
_base_: [base/default.yaml, base/leres_sgd.yaml, base/uts_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: leres_resnext101
  pretrained: imagenet   # timm:resnext101_32x8d.tv_in1k, the torchvision file LeReS started from
loss:
  name: uts_only
train:
  run_dir: runs/uts_only_leres
