# Ablation (paper Table 6): plain CV, 5 completion maps in encoder and decoder.
# Train: python -m smapkit.train +model=spa_cv_both5 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_cv_both5 completer=spa
defaults:
  - spa
  - _self_
volume: planes
fuse: both
num_prior_features: 5
