# SPA-MVSNet with the ZNCC cost channel (conf/model/spa_zncc.yaml), trained at the ablation presets'
# budget by benchmarks/ablation_weights.py; compare with mvs=spa_ablation.
defaults:
  - spa
  - _self_
weights: ablations/spa_zncc.pt
