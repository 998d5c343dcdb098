# "MiDaS mix": DIML Indoor (UTS) + ReDWeb (UTSS) + MegaDepth (UTS) + 3D movies (UTSS), equal probability.
data:
  train:
    - {name: diml_indoor}
    - {name: redweb}
    - {name: megadepth}
    - {name: stereo_movies}
  # Shorter side to 384 before the random crop, so a crop sees most of a 1-4 Mpx photo.
  transform: {resize_shorter: 384}
