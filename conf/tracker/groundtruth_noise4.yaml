# Paper Table 6, noise setting 4: 100 points, sigma_d 0.8 m, sigma_uv 6.0 px, sigma_t 0.03 m, sigma_R 0.020 deg
# (simulated VIO points at inference; the networks were trained with setting 1).
defaults:
  - groundtruth
  - _self_
num_points: 100
sigma_d: 0.8
sigma_uv: 6.0
sigma_t: 0.03
sigma_R: 0.020
