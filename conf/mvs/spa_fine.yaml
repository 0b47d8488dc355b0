# SPA-MVSNet with the full-size fine stage (issue 24, lever 1; conf/model/spa_fine_full.yaml,
# plugins/networks/fine_stage.py): a coarse network and a stage that matches at 256x192 around
# its depth, trained together (weights/README.md, "Fine stage at the full working size" and
# "spa_fine_full.pt from the joint run"). Beyond the paper; not the default.
defaults:
  - spa
  - _self_
weights: spa_fine_full.pt
