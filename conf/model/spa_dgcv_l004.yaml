# Ablation (paper Table 6): baseline w/ DGCV, lambda = 0.04 m, no completion features.
# Train: python -m smapkit.train +model=spa_dgcv_l004 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_dgcv_l004 completer=spa
defaults:
  - spa
  - _self_
fuse: none
interval: 0.04
