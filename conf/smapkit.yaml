# The primary config: the embedded default run (a synthetic room, ground-truth tracking,
# the paper's keyframe selection, SPA-MVSNet's completion network (weights/spa.pt), plane-sweep
# stereo, Open3D TSDF). `mvs=spa` / `mvs=simplerecon` swap in the networks.
# Every stage group can be swapped: `python -m smapkit mvs=planesweep tracker=groundtruth`
# (a leading `+` is accepted too). `python -m smapkit --plugins` lists what is installed.
defaults:
  - smapkit_schema
  - dataset: synthetic
  - tracker: groundtruth
  - keyframes: penalty
  - completer: spa
  - mvs: planesweep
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
    subdir: ${hydra:job.num}_${hydra:job.override_dirname}
