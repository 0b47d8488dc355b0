# @package _global_
# The paper's MVS-alone protocol (Tables 1, 2, 6): ground-truth poses, simulated VIO points,
# completion + SPA-MVSNet. Sweep the ablations with -m, e.g.
#   python -m smapkit -m +experiment=mvs_alone tracker=groundtruth_noise1,groundtruth_noise2
#   python -m smapkit -m +experiment=mvs_alone tracker.num_points=20,50,100,200,250,300
defaults:
  - override /tracker: groundtruth
  - override /completer: spa
  - override /mvs: spa
