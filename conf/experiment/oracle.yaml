# @package _global_
# The oracle: ground-truth poses and the paper's simulated sparse points (the MVS-alone
# protocol; the old default), everything else as the default run.
# python -m smapkit +experiment=oracle
defaults:
  - override /tracker: groundtruth
