# Ablation (paper Table 6): plain CV, 5 completion maps in the MVS encoder.
# Train: python -m smapkit.train +model=spa_cv_enc5 model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_cv_enc5 completer=spa
defaults:
  - spa
  - _self_
volume: planes
fuse: encoder
num_prior_features: 5
