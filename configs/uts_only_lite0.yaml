# Baseline: LITE0-LRN trained with L_UTS on the UTS part of the MiDaS mix only (DIML Indoor + MegaDepth).
_base_: [base/default.yaml, base/lrn_recipe.yaml, base/uts_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: lite0_lrn
  pretrained: imagenet   # timm:tf_efficientnet_lite0.in1k, the official Lite0-LRN's start
loss:
  name: uts_only
train:
  run_dir: runs/uts_only_lite0
