# Periodic validation on NYUv2 (654 test images, cap 10, δ) and TUM (cap 10, δ).
# These are zero-shot test sets: best.pt is for monitoring; report last.pt as the paper does.
eval:
  every: 10000
  best_metric: scale/delta1_err
  sets:
    - {name: nyu, split: test, protocol: nyu}
    - {name: tum, split: test, protocol: tum, max_samples: 500}
