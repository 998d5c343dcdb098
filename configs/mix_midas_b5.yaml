# GP² (Table 1): B5-LRN trained with L_mixture on the MiDaS mix.
_base_: [base/default.yaml, base/lrn_recipe.yaml, base/midas_mix.yaml, base/eval_zero_shot.yaml]
model:
  name: b5_lrn
  pretrained: imagenet   # timm:tf_efficientnet_b5.aa_in1k, the official B5-LRN's start
train:
  run_dir: runs/mix_midas_b5
