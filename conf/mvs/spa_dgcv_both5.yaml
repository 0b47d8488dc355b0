# Ablation (paper Table 6): DGCV, 5 completion maps in encoder and decoder, with the weights trained by +model=spa_dgcv_both5.
defaults:
  - spa
  - _self_
weights: ablations/spa_dgcv_both5.pt
