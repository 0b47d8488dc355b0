# SPA-MVSNet with the full-size fine stage (issue 24, lever 1; conf/model/spa_fine_full.yaml,
# plugins/networks/fine_stage.py): the shipped spa.pt's network unchanged, plus a stage trained
# alone on top of it that matches at 256x192 around its depth (weights/README.md, "Fine stage at
# the full working size"). Beyond the paper; not the default.
defaults:
  - spa
  - _self_
weights: spa_fine_full.pt
