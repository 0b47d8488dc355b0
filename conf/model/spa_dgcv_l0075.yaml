# Ablation (paper Table 6): baseline w/ DGCV, lambda = 0.075 m, no completion features.
# Train: python -m smapkit.train +model=spa_dgcv_l0075 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_dgcv_l0075 completer=spa
defaults:
  - spa
  - _self_
fuse: none
interval: 0.075
