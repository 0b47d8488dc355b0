"""Training tuples: the run-time keyframe rules on a rendered scene, and a time split of it."""
from __future__ import annotations

import pytest

from smapkit.errors import SmapkitError
from smapkit.tuples import SampleOptions, TupleDataset, TupleSpec, load_tuples


@pytest.fixture(scope="module")
def scene_root(tmp_path_factory):
    from smapkit.world.training import TrainingConfig, write_training_set

    root = tmp_path_factory.mktemp("tuples")
    write_training_set(root, TrainingConfig(scenes=1, frames_per_scene=40, width=96, height=64, seed=3))
    return root


def test_a_time_split_keeps_every_view_of_every_tuple_in_its_frames(scene_root, monkeypatch, tmp_path):
    monkeypatch.setenv("SMAPKIT_CACHE", str(tmp_path))
    spec = TupleSpec(num_sources=2)
    whole = load_tuples("scannet", str(scene_root), spec)[0]
    first = load_tuples("scannet", str(scene_root), spec, loader={"max_frames": 25})[0]
    assert max(max(t) for t in whole.tuples) >= 25                    # the split can fail
    assert first.tuples and max(max(t) for t in first.tuples) < 25
    assert set(first.tuples) <= set(whole.tuples)                      # same rules on fewer frames
    later = load_tuples("scannet", str(scene_root), spec, loader={"start": 25})[0]
    assert later.loader == (("start", 25),)
    sample = TupleDataset("scannet", [later], SampleOptions(height=64, width=96, augment=False))[(0, 0)]
    assert sample["images"].shape == (3, 3, 64, 96)


def test_an_unknown_loader_setting_is_one_line(scene_root, monkeypatch, tmp_path):
    monkeypatch.setenv("SMAPKIT_CACHE", str(tmp_path))
    with pytest.raises(SmapkitError, match="max_frame") as err:
        load_tuples("scannet", str(scene_root), TupleSpec(num_sources=2), loader={"max_frame": 25})
    assert "\n" not in str(err.value)
