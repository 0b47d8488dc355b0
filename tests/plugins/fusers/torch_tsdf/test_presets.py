"""The fuser presets in conf/fuser compose onto the right plugin configs."""
import pytest
from omegaconf import OmegaConf

from smapkit.mapping.config import compose_config
from smapkit_plugins.fusers.open3d_tsdf import Open3DFuserConfig
from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig


@pytest.mark.parametrize("preset, kind", [("open3d_paper", Open3DFuserConfig), ("torch_tsdf_paper", TorchTSDFConfig),
                                          ("open3d_filtered", Open3DFuserConfig),
                                          ("torch_tsdf_filtered", TorchTSDFConfig)])
def test_presets(preset, kind):
    cfg = compose_config([f"fuser={preset}"])
    assert OmegaConf.get_type(cfg.fuser) is kind
    fuser = OmegaConf.to_object(cfg.fuser)
    if preset.endswith("paper"):   # ANCHORS.md: voxel 0.01 m, truncation 0.15 m, depth 0.1-5 m, weight 64, 8^3
        assert (fuser.voxel_size, fuser.sdf_trunc, fuser.depth_min, fuser.depth_max, fuser.max_weight,
                fuser.block_resolution) == (0.01, 0.15, 0.1, 5.0, 64.0, 8)
    else:
        assert fuser.voxel_size == 0.02 and fuser.edge_threshold == 0.05
