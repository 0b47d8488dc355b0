# Ablation (paper Table 6): baseline w/ DGCV, lambda = 0.02 m, no completion features.
# Train: python -m smapkit.train +model=spa_dgcv_l002 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_dgcv_l002 completer=spa
defaults:
  - spa
  - _self_
fuse: none
interval: 0.02
