# @package data
# Training sparse points like the gtsam_vio tracker's landmarks instead of the paper's noise:
# python -m smapkit.train +model=spa +sparse=vio_like ...
# Measured on the VIO's tuning sequences 1e / 1m / 2e / 4m (benchmarks/sparse_realism.py: the points the completer was handed
# against the ground-truth depth; docs/training.md, "Sparse points like the tracker's"): about 110
# per keyframe, median depth error 2.7 % of the depth, 47 % within 5 cm, 9 % more than 0.3 m off.
# These settings draw, at 256x192 on the same frames: 110, 2.6 %, 44 %, 10 % (sparse_realism.md). The paper's noise
# (the defaults) draws 240 points, 14 %, 8 %, 54 %.
num_points: 110
sigma_uv: 0.5
sigma_d_rel: 0.03
sigma_d_share: 0.08
