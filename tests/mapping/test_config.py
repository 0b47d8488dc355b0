from pathlib import Path

import pytest

from smapkit.mapping.config import compose_config, normalise_overrides, validate_overrides
from smapkit.core.errors import SmapkitError
from smapkit.core.registry import default_registry

ROOT = Path(__file__).resolve().parents[2]


def test_plus_and_plain_group_choices_are_the_same():
    assert normalise_overrides(["+tracker=groundtruth", "++mvs=planesweep", "+pipeline.x=1", "fuser=open3d"]) == \
        ["tracker=groundtruth", "mvs=planesweep", "+pipeline.x=1", "fuser=open3d"]


def test_unknown_choice_is_one_line_listing_choices():
    with pytest.raises(SmapkitError) as err:
        validate_overrides(["mvs=nope"], default_registry())
    msg = str(err.value)
    assert "unknown mvs 'nope'" in msg and "planesweep" in msg and "\n" not in msg


def test_unknown_choice_inside_a_sweep_is_caught():
    with pytest.raises(SmapkitError, match="unknown mvs 'bogus'"):
        validate_overrides(["mvs=planesweep,bogus"], default_registry())


def test_malformed_override_is_one_line():
    with pytest.raises(SmapkitError, match="malformed override") as err:
        validate_overrides(["mvs=[unclosed"], default_registry())
    assert "\n" not in str(err.value)


def test_compose_default_and_plus_override():
    cfg = compose_config([])
    assert cfg.pipeline.parallel is True
    cfg2 = compose_config(["+tracker=groundtruth", "+mvs=planesweep", "mvs.num_planes=8"])
    assert cfg2.mvs.num_planes == 8
    cfg3 = compose_config(["pipeline.threads.torch=2", "pipeline.threads.opencv=null"])
    assert cfg3.pipeline.threads.torch == 2 and cfg3.pipeline.threads.opencv is None


def test_bad_key_or_value_is_one_line_naming_it():
    from smapkit.mapping.config import check_composes, register_schema
    register_schema(default_registry())
    with pytest.raises(SmapkitError, match="Key 'nonexistent' not in 'PipelineOptions'") as err:
        check_composes(["pipeline.nonexistent=1"])
    assert "\n" not in str(err.value)
    with pytest.raises(SmapkitError, match="could not be converted to Float"):
        check_composes(["dataset.duration_s=abc"])
    check_composes(["mvs.num_planes=8,16", "hydra.run.dir=/tmp/x"])  # sweeps and hydra keys pass


def test_a_long_override_list_makes_a_short_unique_sweep_folder_name():
    from omegaconf import OmegaConf

    from smapkit.mapping.config import JOB_DIRNAME_BYTES, job_dirname

    short = "mvs.num_planes=24,tracker=groundtruth"
    assert job_dirname(short) == short
    a = job_dirname("mvs=spa_dgcv_l002," + "x" * 300)
    b = job_dirname("mvs=spa_dgcv_l002," + "x" * 299 + "y")
    assert len(a.encode()) == len(b.encode()) == JOB_DIRNAME_BYTES and a != b
    assert a.startswith("mvs=spa_dgcv_l002,x")
    assert len(job_dirname("é" * 200).encode()) <= JOB_DIRNAME_BYTES     # never cut inside a character
    assert job_dirname("data.train=/root/data/train") == "data.train=_root_data_train"  # one folder
    assert "/" not in job_dirname("data.train=/a/b," + "x" * 300)
    for name in ("smapkit.yaml", "train.yaml"):                          # both apps' sweeps use it
        subdir = OmegaConf.load(ROOT / "conf" / name).hydra.sweep._get_node("subdir")._value()
        assert "smapkit_dirname" in subdir


def test_the_live_preset_paces_the_frames_and_drops_the_oldest_keyframe():
    live, default = compose_config(["+experiment=live"]), compose_config([])
    assert (live.pipeline.playback_rate, live.pipeline.backlog) == (1.0, "drop_oldest")
    assert (default.pipeline.playback_rate, default.pipeline.backlog) == (0.0, "wait")
    assert live.tracker == default.tracker and live.mvs == default.mvs      # only the pipeline differs
