# Ablation baseline row: SimpleRecon (plain cost volume, no completion features) given the ablation
# presets' budget on top of weights/simplerecon.pt (weights/ablations/README.md).
defaults:
  - simplerecon
  - _self_
weights: ablations/simplerecon.pt
