# mvs=spa_checked: SPA-MVSNet (weights/spa.pt) with the photometric check of its depth, beyond
# the paper: a 24-plane sweep in a +-20 % band around the network's depth refines each pixel and
# keeps those the sweep's filters confirm (planesweep's ZNCC, peak-ratio and two-view checks).
# The band and plane count were chosen on the validation seeds 500 and 501 only
# (benchmarks/results/tables_mvs.md reports it on held-out seeds and the HoloLens frames).
defaults:
  - spa
  - _self_
refine: sweep
