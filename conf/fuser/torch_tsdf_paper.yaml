# fuser=torch_tsdf_paper: smapkit's torch voxel-hashing TSDF with the paper's parameters
# (ANCHORS.md: voxel 0.01 m, truncation 0.15 m, depth 0.1-5 m, max weight 64, blocks of 8^3).
# The CPU default (fuser=torch_tsdf) differs only in its 0.02 m voxels. Add
# fuser.device=cuda to run it on a GPU, as the paper does.
defaults:
  - torch_tsdf
  - _self_

voxel_size: 0.01
block_resolution: 8
sdf_trunc: 0.15
depth_min: 0.1
depth_max: 5.0
max_weight: 64.0
