# Ablation (paper Table 6): DGCV, 4 completion maps in the MVS decoder.
# Train: python -m smapkit.train +model=spa_dgcv_dec4 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_dgcv_dec4 completer=spa
defaults:
  - spa
  - _self_
fuse: decoder
num_prior_features: 4
