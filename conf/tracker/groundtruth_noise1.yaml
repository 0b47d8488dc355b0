# Paper Table 6, noise setting 1: 250 points, sigma_d 0.45 m, sigma_uv 3.0 px, sigma_t 0.005 m, sigma_R 0.010 deg
# (simulated VIO points at inference; the networks were trained with setting 1).
defaults:
  - groundtruth
  - _self_
num_points: 250
sigma_d: 0.45
sigma_uv: 3.0
sigma_t: 0.005
sigma_R: 0.010
