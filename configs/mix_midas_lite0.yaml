# GP² (Table 1): LITE0-LRN trained with L_mixture on the MiDaS mix.
_base_: [base/default.yaml, base/lrn_recipe.yaml, base/midas_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: lite0_lrn
  pretrained: imagenet   # timm:tf_efficientnet_lite0.in1k, the official Lite0-LRN's start
train:
  run_dir: runs/mix_midas_lite0
