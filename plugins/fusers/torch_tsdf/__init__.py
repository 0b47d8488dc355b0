"""``fuser=torch_tsdf``: smapkit's voxel-hashing TSDF on torch (see :mod:`.fuser`).

Modules: ``hashing`` (the growing block hash and voxel tensors), ``integrate`` (frustum
block allocation and the projective TSDF update), ``raycast`` (depth and normals from the
volume), ``mc_table`` and ``meshing`` (incremental vectorised marching cubes), ``fuser``
(the plugin).
"""
from smapkit.core.interfaces import PluginSpec
from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig

SPEC = PluginSpec(name="torch_tsdf", config=TorchTSDFConfig,
                  description="voxel-hashing TSDF on torch (CPU/CUDA), incremental marching cubes",
                  target="smapkit_plugins.fusers.torch_tsdf.fuser:TorchTSDFFuser")

__all__ = ["SPEC", "TorchTSDFConfig"]
