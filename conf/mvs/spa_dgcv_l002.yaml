# Ablation (paper Table 6): baseline w/ DGCV, lambda = 0.02 m, no completion features, with the weights trained by +model=spa_dgcv_l002.
defaults:
  - spa
  - _self_
weights: ablations/spa_dgcv_l002.pt
