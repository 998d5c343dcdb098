# The LeReS training scheme itself: LeReS network, LeReS mix, LeReS losses (ILNR + ranking + ...), SGD.
_base_: [base/default.yaml, base/leres_sgd.yaml, base/leres_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: leres_resnext101
  pretrained: imagenet   # timm:resnext101_32x8d.tv_in1k, the torchvision file LeReS started from
  # The LeReS losses see the raw head (depth up to shift and scale), not log(d - min + 0.01);
  # such a model is scored with the UTSS alignment.
  options: {output: log_depth}
loss:
  name: leres
train:
  run_dir: runs/leres_recipe
