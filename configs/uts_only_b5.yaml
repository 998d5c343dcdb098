# Baseline: B5-LRN trained with L_UTS on the UTS part of the MiDaS mix only (DIML Indoor + MegaDepth).
_base_: [base/default.yaml, base/lrn_recipe.yaml, base/uts_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: b5_lrn
  pretrained: imagenet   # timm:tf_efficientnet_b5.aa_in1k, the official B5-LRN's start
loss:
  name: uts_only
train:
  run_dir: runs/uts_only_b5
