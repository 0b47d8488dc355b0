# Ablation reference row: SPA-MVSNet trained at the ablation presets' budget (weights/ablations/README.md:
# from weights/simplerecon.pt, the same steps and samples as every preset), not the shipped spa.pt.
defaults:
  - spa
  - _self_
weights: ablations/spa.pt
