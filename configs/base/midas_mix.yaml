# "MiDaS mix": DIML Indoor (UTS) + ReDWeb (UTSS) + MegaDepth (UTS) + 3D movies (UTSS), equal probability.
data:
  train:
    - {name: diml_indoor}
    - {name: redweb}
    - {name: megadepth}
    - {name: stereo_movies}
