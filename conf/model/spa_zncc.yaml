# Beyond the paper (issue on learned depth, lever 2): SPA-MVSNet whose cost volume also gets the
# gray images' 3x3 ZNCC, invariant to exposure and camera response without training.
# Train: python -m smapkit.train +model=spa_zncc model.completion_weights=STAGE1.pt
# Run:   python -m smapkit +mvs=spa_zncc completer=spa
defaults:
  - spa
  - _self_
zncc: true
