# "LeReS mix": Taskonomy + 3D Ken Burns + DIML Outdoor (metric, UTS for the loss) + Holopix50k + HRWSI (UTSS).
data:
  train:
    - {name: taskonomy}
    - {name: kenburns3d}
    - {name: diml_outdoor}
    - {name: holopix50k}
    - {name: hrwsi}
  # Shorter side to 448 before the random crop, so a crop sees most of a 1-4 Mpx photo.
  transform: {resize_shorter: 448}
