# The primary config: the embedded default run (a synthetic room, visual-inertial
# tracking (gtsam_vio), the paper's keyframe selection, SPA-MVSNet's
# completion network and SPA-MVSNet (weights/spa.pt) with the photometric check of its depth
# (mvs=spa_checked), Open3D TSDF). `+experiment=oracle` tracks with ground-truth poses instead.
# `mvs=spa` is the network alone, `mvs=planesweep` the classical matcher, `mvs=simplerecon` the
# baseline network. Every stage group can be swapped: `python -m smapkit mvs=planesweep tracker=gtsam_vo`
# (a leading `+` is accepted too). `python -m smapkit --plugins` lists what is installed.
defaults:
  - smapkit_schema
  - dataset: synthetic
  - tracker: gtsam_vio
  - keyframes: penalty
  - completer: spa
  - mvs: spa_checked
  - fuser: open3d
  - viewer: none      # viewer=rerun: live 3D view / recording.rrd
  - _self_

hydra:
  job:
    name: smapkit
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra:job.num}_${smapkit_dirname:${hydra:job.override_dirname}}
