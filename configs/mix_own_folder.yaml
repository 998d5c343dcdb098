# GP² on the MiDaS mix plus a folder of your own depth data (README "Train on your own data").
# The recipe, the model and its model.pretrained are mix_midas_lite0.yaml's; the folder holds
# dataset.yaml, images/ and depth/ (gp2/data/adapters/_folderbase.py). Once, then train:
#   python scripts/make_manifest.py depth_folder --root /data/my_depth
#   GP2_DATA_ROOT=/data python scripts/train.py --config mix_own_folder data.roots.depth_folder=/data/my_depth
_base_: [mix_midas_lite0.yaml]
data:
  train:  # a list replaces the base's: the MiDaS mix and the folder, drawn with equal probability
    - {name: diml_indoor}
    - {name: redweb}
    - {name: megadepth}
    - {name: stereo_movies}
    - {name: depth_folder}
train:
  run_dir: runs/mix_own_folder
