# The base of scripts/ablation_uts_ratio.py (the paper's UTS-ratio ablation on synthetic scenes).
# The script fills data.train, loss.name, model.name, crop size and the step budget per run;
# everything else (optimizer, augmentation, seeds) is shared by every run of the ablation.
_base_: [base/default.yaml, base/lrn_recipe.yaml]
model:
  name: small_lrn
data:
  roots: {synthetic: null}
  train:
    - name: synthetic            # placeholder, replaced per run
      options: {num: 16, size: [96, 128]}
  crop_size: [96, 128]
  num_workers: 0
  transform: {scale_jitter: [1.0, 1.0]}
train:
  max_steps: 1500
  batch_size: 12
  run_dir: runs/ablation_uts_ratio
  log_every: 50
  image_every: 0
  save_every: 500
  keep_last: 0
  progress: true
eval:
  short_side: 96
