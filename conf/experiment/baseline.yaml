# @package _global_
# The paper's baseline system: VIO + SimpleRecon + TSDF fusion (no depth completion).
# python -m smapkit +experiment=baseline
defaults:
  - override /tracker: gtsam_vio
  - override /completer: none
  - override /mvs: simplerecon
  - override /fuser: open3d
