"""Training tuples: the run-time keyframe rules on a rendered scene, and a time split of it."""
from __future__ import annotations

import pytest

from smapkit.core.errors import SmapkitError
from smapkit.training.tuples import SampleOptions, TupleDataset, TupleSpec, load_tuples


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


def test_a_pose_error_moves_only_the_sources_the_network_sees(scene_root, monkeypatch, tmp_path):
    import numpy as np
    import torch

    monkeypatch.setenv("SMAPKIT_CACHE", str(tmp_path))
    scene = load_tuples("scannet", str(scene_root), TupleSpec(num_sources=2))[0]
    exact = TupleDataset("scannet", [scene], SampleOptions(height=64, width=96))
    noisy = TupleDataset("scannet", [scene], SampleOptions(height=64, width=96, pose_sigma_t=0.01,
                                                           pose_sigma_deg=0.2))
    steps, angles = [], []
    for i in range(len(exact)):
        a, b = exact[(i, 7)], noisy[(i, 7)]
        assert torch.equal(a["images"], b["images"]) and torch.equal(a["sparse"], b["sparse"])
        assert torch.equal(a["world_T_cam"], a["gt_world_T_cam"]) and torch.equal(a["gt_world_T_cam"],
                                                                                 b["gt_world_T_cam"])
        assert torch.equal(b["world_T_cam"][0], b["gt_world_T_cam"][0])    # the reference stays exact
        err = (torch.linalg.inv(b["gt_world_T_cam"][1:]) @ b["world_T_cam"][1:]).double().numpy()
        steps.append(err[:, :3, 3])
        angles.append(np.degrees(np.arccos(np.clip((np.trace(err[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1))))
    steps, angles = np.concatenate(steps), np.concatenate(angles)
    assert steps.std() == pytest.approx(0.01, rel=0.35)
    assert np.median(angles) == pytest.approx(0.2 * 1.54, rel=0.35)   # median of a 3-axis Gaussian norm


def test_the_tracker_and_the_selector_of_the_tuples_are_settings(scene_root, monkeypatch, tmp_path):
    """``data.tracker`` / ``data.keyframes`` (TupleSpec) are built through the registry; a plugin
    whose config lacks the setting the tuples give it is one line naming the setting."""
    monkeypatch.setenv("SMAPKIT_CACHE", str(tmp_path))
    default = load_tuples("scannet", str(scene_root), TupleSpec(num_sources=2))[0]
    named = load_tuples("scannet", str(scene_root), TupleSpec(num_sources=2, tracker="groundtruth",
                                                              keyframes="penalty"))[0]
    assert named.tuples == default.tuples
    with pytest.raises(SmapkitError, match="data.tracker=gtsam_vio") as err:
        load_tuples("scannet", str(scene_root), TupleSpec(num_sources=2, tracker="gtsam_vio"))
    assert "\n" not in str(err.value) and "keyframe_distance" in str(err.value)
    with pytest.raises(SmapkitError, match="unknown keyframes 'nope'"):
        load_tuples("scannet", str(scene_root), TupleSpec(num_sources=2, keyframes="nope"))


def test_the_index_cache_key_of_the_default_plugins_is_the_one_before_they_were_settings():
    assert TupleSpec(num_sources=2).cache_fields() == {"num_sources": 2, "keyframe_distance": 0.1}
    assert TupleSpec(keyframes="other").cache_fields()["keyframes"] == "other"
