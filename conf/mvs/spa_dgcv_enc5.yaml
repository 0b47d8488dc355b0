# Ablation (paper Table 6): DGCV, 5 completion maps in the MVS encoder, with the weights trained by +model=spa_dgcv_enc5.
defaults:
  - spa
  - _self_
weights: ablations/spa_dgcv_enc5.pt
