# UTS-ratio ablation (paper Fig. 4): NYUv2 raw split per sample into a UTS share (depth x unknown
# scale) and a UTSS share (disparity a/d + b). GP² trains on both shares:
#   python scripts/train.py --config ablation_nyu_uts_ratio data.train.0.options.uts_ratio=0.1 \
#       train.run_dir=runs/nyu_gp2_r0.1
# UTS-only on the same UTS share:
#   ... loss.name=uts_only data.train.0.options.part=uts train.run_dir=runs/nyu_uts_r0.1
_base_: [base/default.yaml, base/lrn_recipe.yaml]
model:
  name: lite0_lrn
  pretrained: imagenet   # timm:tf_efficientnet_lite0.in1k, the official Lite0-LRN's start
data:
  train:
    - name: nyu_raw
      options: {uts_ratio: 0.2, part: all, seed: 0}
train:
  max_steps: 40000
  run_dir: runs/ablation_nyu_uts_ratio
eval:
  every: 5000
  sets:
    - {name: nyu, split: test, protocol: nyu}
