# The primary config: the embedded default run (a synthetic room, ground-truth tracking,
# the paper's keyframe selection, interpolated sparse depth, plane-sweep stereo, Open3D TSDF).
# Every stage group can be swapped: `python -m smapkit mvs=planesweep tracker=groundtruth`
# (a leading `+` is accepted too). `python -m smapkit --plugins` lists what is installed.
defaults:
  - smapkit_schema
  - dataset: synthetic
  - tracker: groundtruth
  - keyframes: penalty
  - completer: interp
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
