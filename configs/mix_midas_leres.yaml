# GP² on the MiDaS mix with the LeReS network (ResNeXt101), trained with L_mixture and the SGD scheme.
_base_: [base/default.yaml, base/leres_sgd.yaml, base/midas_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: leres_resnext101
  pretrained: imagenet   # timm:resnext101_32x8d.tv_in1k, the torchvision file LeReS started from
train:
  run_dir: runs/mix_midas_leres
