# fuser=open3d_paper: Open3D's voxel-block grid with the paper's TSDF parameters
# (ANCHORS.md: voxel 0.01 m, truncation 0.15 m, depth 0.1-5 m, max weight 64, blocks of 8^3).
# The CPU default (fuser=open3d) differs only in its 0.02 m voxels.
defaults:
  - open3d
  - _self_

voxel_size: 0.01
block_resolution: 8
sdf_trunc: 0.15
depth_min: 0.1
depth_max: 5.0
max_weight: 64.0
