# Paper Table 6, noise setting 2: 150 points, sigma_d 0.6 m, sigma_uv 5.0 px, sigma_t 0.02 m, sigma_R 0.015 deg
# (simulated VIO points at inference; the networks were trained with setting 1).
defaults:
  - groundtruth
  - _self_
num_points: 150
sigma_d: 0.6
sigma_uv: 5.0
sigma_t: 0.02
sigma_R: 0.015
