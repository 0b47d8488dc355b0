# Ablation (paper Table 6): DGCV, 4 completion maps in the MVS encoder, with the weights trained by +model=spa_dgcv_enc4.
defaults:
  - spa
  - _self_
weights: ablations/spa_dgcv_enc4.pt
