# Paper Table 6, noise setting 5: 50 points, sigma_d 0.8 m, sigma_uv 6.0 px, sigma_t 0.05 m, sigma_R 0.040 deg
# (simulated VIO points at inference; the networks were trained with setting 1).
defaults:
  - groundtruth
  - _self_
num_points: 50
sigma_d: 0.8
sigma_uv: 6.0
sigma_t: 0.05
sigma_R: 0.040
