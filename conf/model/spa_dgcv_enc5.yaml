# Ablation (paper Table 6): DGCV, 5 completion maps in the MVS encoder.
# Train: python -m smapkit.train +model=spa_dgcv_enc5 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_dgcv_enc5 completer=spa
defaults:
  - spa
  - _self_
fuse: encoder
num_prior_features: 5
