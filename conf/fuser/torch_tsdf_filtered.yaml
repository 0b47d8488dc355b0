# fuser=torch_tsdf_filtered: the CPU default plus the two outlier filters that made fused depth
# better on both the synthetic default and the real HoloLens frames in
# benchmarks/results/fusion.md: depth-edge pixels dropped, and only voxels seen by at least two
# keyframes meshed / hit by rays. (The values were set before any fused number was measured;
# picking this variant for a preset used the numbers of both datasets.)
defaults:
  - torch_tsdf
  - _self_

edge_threshold: 0.05
min_weight: 1.5
