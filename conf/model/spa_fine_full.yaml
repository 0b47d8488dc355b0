# Beyond the paper (issue 24, lever 1): the fine matching stage at the full working size
# (plugins/networks/fine_stage.py): 8 hypotheses log-spaced 3 % apart around the network's
# upsampled depth, matched against the first 3 sources, soft-argmax plus a bounded residual;
# trained alone on top of a trained network (its weights stay as they are).
# python -m smapkit.train +model=spa_fine_full model.completion_weights=weights/spa.pt train.init=weights/spa.pt ...
defaults:
  - spa
  - _self_
fine_hypotheses: 8
fine_spacing: 0.03
fine_stride: 1
fine_residual: true
fine_sources: 3
fine_width: 16
freeze_coarse: true
