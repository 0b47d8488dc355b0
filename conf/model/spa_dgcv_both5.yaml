# Ablation (paper Table 6): DGCV, 5 completion maps in encoder and decoder.
# Train: python -m smapkit.train +model=spa_dgcv_both5 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_dgcv_both5 completer=spa
defaults:
  - spa
  - _self_
fuse: both
num_prior_features: 5
