# fuser=open3d_filtered: the Open3D default plus the outlier filters of torch_tsdf_filtered
# (depth-edge pixels dropped; voxels meshed only after two observations).
defaults:
  - open3d
  - _self_

edge_threshold: 0.05
min_observations: 2
