# Beyond the paper: SPA-MVSNet with a fine matching stage at 1/2 (plugins/networks/fine_stage.py),
# trained alone on top of a trained network (its weights stay as they are).
# python -m smapkit.train +model=spa_fine model.completion_weights=weights/spa.pt train.init=weights/spa.pt ...
defaults:
  - spa
  - _self_
fine_hypotheses: 12
fine_spacing: 0.02
freeze_coarse: true
