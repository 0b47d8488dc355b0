"""TSDF fusers: Open3D's voxel-block grid and the torch voxel-hashing TSDF."""
