# Ablation (paper Table 6): plain CV, 5 completion maps in the MVS decoder, with the weights trained by +model=spa_cv_dec5.
defaults:
  - spa
  - _self_
weights: ablations/spa_cv_dec5.pt
