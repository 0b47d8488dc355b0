# Ablation (paper Table 6): DGCV, 4 completion maps in the MVS decoder, with the weights trained by +model=spa_dgcv_dec4.
defaults:
  - spa
  - _self_
weights: ablations/spa_dgcv_dec4.pt
