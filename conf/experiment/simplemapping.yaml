# @package _global_
# SimpleMapping: VIO + sparse-point depth completion + SPA-MVSNet + TSDF fusion.
# python -m smapkit +experiment=simplemapping
defaults:
  - override /tracker: gtsam_vio
  - override /completer: spa
  - override /mvs: spa
  - override /fuser: open3d
