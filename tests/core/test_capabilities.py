"""The optional capabilities are declared in smapkit.core (interface attributes with defaults,
runtime-checkable protocols) and the core reads them through those declarations."""
import numpy as np
import pytest

from smapkit.core.capabilities import (AdaptableMVS, SavableFuser, StageTiming, PluginStats, declared,
                                       handed_to)
from smapkit.core.interfaces import DepthCompleter, KeyframeMap, KeyframeSelector, MVSNet, Tracker
from smapkit.core.types import (DepthPrior, Frame, Keyframe, KeyframeWindow, Observations, PinholeCamera,
                                TrackingResult, without_ground_truth)
from smapkit.testing import build

CAMERA = PinholeCamera(4, 3, 2.0, 2.0, 1.5, 1.0)


def _frame(index=0, gt=True):
    return Frame(index, index, np.zeros((3, 4), np.uint8), CAMERA,
                 gt_world_T_cam=np.eye(4) if gt else None, gt_depth=np.ones((3, 4), np.float32) if gt else None)


def _keyframe(i=0):
    return Keyframe(i, i, i, np.zeros((3, 4), np.uint8), CAMERA, np.eye(4), Observations.empty(),
                    np.ones((3, 4), np.float32), np.eye(4))


def test_the_interfaces_declare_every_capability_attribute_with_its_default():
    assert (Tracker.reads_ground_truth, Tracker.scale_observable, Tracker.trajectory_align,
            Tracker.claims_accuracy) == (False, True, "se3", True)
    assert KeyframeSelector.history is None
    assert (DepthCompleter.gives_prior, DepthCompleter.provides_decoder_features) == (True, False)
    assert (MVSNet.claims_accuracy, MVSNet.requires_decoder_features) == (True, False)


def test_declared_reads_a_plugins_value_else_the_interfaces_default():
    class Oracle(Tracker):
        reads_ground_truth = True

        def track(self, frame):
            raise NotImplementedError

    class DuckTyped:        # does not subclass the interface: gets the same default
        pass

    assert declared(Oracle(), Tracker, "reads_ground_truth") is True
    assert declared(DuckTyped(), Tracker, "reads_ground_truth") is False
    assert declared(DuckTyped(), Tracker, "trajectory_align") == "se3"
    with pytest.raises(AttributeError):
        declared(Oracle(), Tracker, "reads_groundtruth")        # a misspelt capability fails


def test_built_in_plugins_declare_what_they_offer():
    assert declared(build("tracker", "groundtruth"), Tracker, "reads_ground_truth") is True
    assert declared(build("completer", "none"), DepthCompleter, "gives_prior") is False
    assert declared(build("mvs", "prior"), MVSNet, "claims_accuracy") is False
    for name in ("open3d", "torch_tsdf"):
        assert isinstance(build("fuser", name), SavableFuser)
    assert not isinstance(build("mvs", "planesweep"), AdaptableMVS)
    from smapkit_plugins.networks.plugins import SpaCompleter, SpaMVS
    from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioTracker

    assert issubclass(SpaMVS, AdaptableMVS) and SpaMVS.requires_decoder_features
    assert SpaCompleter.provides_decoder_features
    assert issubclass(GtsamVioTracker, StageTiming) and issubclass(GtsamVioTracker, PluginStats)
    tracker = build("tracker", "groundtruth")
    assert not isinstance(tracker, StageTiming) and not isinstance(tracker, PluginStats)


def test_the_registry_names_the_plugins_declaring_a_capability():
    from smapkit.core.registry import default_registry

    assert default_registry().declaring("completer", "provides_decoder_features") == ["spa"]
    assert default_registry().declaring("mvs", "requires_decoder_features") == ["spa"]


def test_a_savable_fuser_needs_both_save_and_load():
    class SavesOnly:
        def save(self, folder): ...

    class Both(SavesOnly):
        def load(self, folder): ...

    assert not isinstance(SavesOnly(), SavableFuser) and isinstance(Both(), SavableFuser)


def test_without_ground_truth_strips_frames_keyframes_windows_and_results():
    frame, kf = _frame(), _keyframe()
    assert without_ground_truth(frame).gt_depth is None and without_ground_truth(frame).gt_world_T_cam is None
    assert frame.gt_depth is not None                          # a copy: the original keeps it
    bare = _frame(gt=False)
    assert without_ground_truth(bare) is bare
    window = without_ground_truth(KeyframeWindow(kf, (_keyframe(1),)))
    assert all(k.gt_depth is None and k.gt_world_T_cam is None for k in (window.reference, *window.sources))
    result = without_ground_truth(TrackingResult(0, 0, np.eye(4), keyframe=kf))
    assert result.keyframe.gt_depth is None and result.keyframe.image is kf.image


def test_only_a_tracker_declaring_reads_ground_truth_is_handed_it():
    class Oracle:
        reads_ground_truth = True

    frame = _frame()
    assert handed_to(Oracle(), frame) is frame
    assert handed_to(object(), frame).gt_depth is None and handed_to(object(), frame).gt_world_T_cam is None


def test_a_map_without_ground_truth_stores_keyframes_without_it():
    kmap = KeyframeMap(keep_ground_truth=False)
    kmap.add(_keyframe(0))
    kmap.update_pose(0, np.eye(4))
    kf = kmap.get(0)
    assert kf.gt_depth is None and kf.gt_world_T_cam is None and kf.image is not None
    plain = KeyframeMap()
    plain.add(_keyframe(0))
    assert plain.get(0).gt_depth is not None


def test_keyframe_windows_without_ground_truth_are_the_same_windows_without_it():
    from smapkit.core.interfaces import keyframe_windows
    from smapkit.testing import small_sequence

    _, ds = small_sequence()

    def windows(ground_truth):
        return list(keyframe_windows(ds, build("tracker", "groundtruth"), build("keyframes", "penalty"),
                                     max_frames=30, ground_truth=ground_truth))

    kept, blind = windows(True), windows(False)
    assert len(kept) == len(blind) >= 2
    for a, b in zip(kept, blind):
        keyframes_a, keyframes_b = (a.reference, *a.sources), (b.reference, *b.sources)
        assert [k.keyframe_id for k in keyframes_a] == [k.keyframe_id for k in keyframes_b]
        assert all(k.gt_depth is not None for k in keyframes_a)
        assert all(k.gt_depth is None and k.gt_world_T_cam is None for k in keyframes_b)
        for x, y in zip(keyframes_a, keyframes_b):
            assert np.array_equal(x.world_T_cam, y.world_T_cam) and np.array_equal(x.image, y.image)
            assert np.array_equal(x.observations.depth, y.observations.depth)


def test_a_prior_has_typed_decoder_features():
    prior = DepthPrior(np.zeros((3, 4), np.float32))
    assert prior.decoder_features is None
