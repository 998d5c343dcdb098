# The UTS part of the MiDaS mix only: DIML Indoor + MegaDepth.
data:
  train:
    - {name: diml_indoor}
    - {name: megadepth}
