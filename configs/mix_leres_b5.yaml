# GP² on the LeReS mix: B5-LRN trained with L_mixture (metric datasets count as UTS).
_base_: [base/default.yaml, base/lrn_recipe.yaml, base/leres_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: b5_lrn
  pretrained: imagenet   # timm:tf_efficientnet_b5.aa_in1k, the official B5-LRN's start
train:
  run_dir: runs/mix_leres_b5
