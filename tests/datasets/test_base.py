"""What every loader shares: skip counting, frame selection, the dataset folder, configs, entry points."""
import logging

import pytest
from omegaconf import OmegaConf

from smapkit.datasets.base import DatasetConfig, SkipCounter, as_config, dataset_root, select_frames
from smapkit.core.errors import DataError, SmapkitError

LOADERS = ["euroc", "tum", "scannet", "sevenscenes", "eth3d", "folder", "synthetic"]


def test_skip_counter_warns_once_per_reason(caplog):
    skips = SkipCounter("ds")
    with caplog.at_level(logging.WARNING, logger="smapkit.datasets"):
        for i in range(5):
            skips.add("bad row", f"f:{i}")
        skips.add("other", "g", 3)
    assert skips.counts == {"bad row": 5, "other": 3}
    assert caplog.text.count("bad row") == 1


def test_select_frames_and_bad_selection():
    cfg = DatasetConfig(path="x", start=2, stride=3, max_frames=2)
    assert select_frames(list(range(20)), cfg) == [2, 5]
    with pytest.raises(SmapkitError):
        select_frames([1], DatasetConfig(path="x", stride=0))


def test_missing_path_says_what_layout_is_expected(tmp_path):
    with pytest.raises(DataError, match="expected layout: images/"):
        dataset_root(DatasetConfig(path=str(tmp_path / "nope")), "images/ and K.txt")
    with pytest.raises(DataError, match="no dataset path"):
        dataset_root(DatasetConfig(), "images/")


@pytest.mark.parametrize("module", LOADERS)
def test_every_loader_spec_is_a_structured_config(module):
    mod = __import__(f"smapkit.datasets.{module}", fromlist=["SPEC"])
    spec = mod.SPEC
    cfg = OmegaConf.structured(spec.config)                  # Hydra-compatible field types
    assert "start" in cfg and "stride" in cfg and "max_frames" in cfg
    assert spec.description and "\n" not in spec.description
    assert callable(spec.target)
    # a DictConfig converts back to the dataclass the loader expects
    assert isinstance(as_config(cfg, spec.config), spec.config)


def test_entry_points_name_every_loader():
    from smapkit.core.registry import Registry

    specs = Registry().specs("dataset")
    assert {"synthetic", "euroc", "tum", "scannet", "7scenes", "eth3d", "folder"} <= set(specs)
    assert specs["7scenes"].config.__name__ == "SevenScenesConfig"
    configs = [s.config for s in specs.values()]
    assert len(set(configs)) == len(configs)                 # each config type picks one plugin
