"""The shared suites catch stubs: an identity-pose tracker and a zero-depth completer fail
them, while a plugin that declares what it does not claim is checked for that instead."""
import numpy as np
import pytest

from smapkit.interfaces import DepthCompleter, Tracker
from smapkit.testing import DepthCompleterSuite, TrackerSuite, build
from smapkit.types import DepthPrior, Keyframe, Observations, TrackingResult


class IdentityTracker(Tracker):
    """Identity poses, a keyframe every 5 frames: the right shapes, no tracking."""

    claims_accuracy = True

    def __init__(self):
        self.count = 0

    def track(self, frame):
        keyframe = None
        if frame.index % 5 == 0:
            keyframe = Keyframe(self.count, frame.index, frame.timestamp_ns, frame.image, frame.camera,
                                np.eye(4), Observations.empty(), frame.gt_depth, frame.gt_world_T_cam)
            self.keyframe_map.add(keyframe)
            self.count += 1
        return TrackingResult(frame.index, frame.timestamp_ns, np.eye(4), True, keyframe)


class ZeroCompleter(DepthCompleter):
    def complete(self, image, sparse_depth, camera):
        return DepthPrior(np.zeros(sparse_depth.shape, np.float32))


class ConstantCompleter(DepthCompleter):
    gives_prior = False  # declares no prior, but returns one

    def complete(self, image, sparse_depth, camera):
        return DepthPrior(np.ones(sparse_depth.shape, np.float32))


def test_an_identity_tracker_passes_the_shape_checks_but_fails_the_pose_check():
    suite = TrackerSuite()
    suite.test_one_pose_per_frame_and_keyframes_in_map(IdentityTracker())
    with pytest.raises(AssertionError, match="ATE"):
        suite.test_poses_lie_near_the_ground_truth(IdentityTracker())
    suite.test_poses_lie_near_the_ground_truth(build("tracker", "groundtruth"))  # a real one passes


def test_a_zero_completer_fails_unless_it_declares_no_prior():
    suite = DepthCompleterSuite()
    suite.test_prior_is_dense_float_depth_of_the_image_size(ZeroCompleter())
    with pytest.raises(AssertionError, match="zero prior"):
        suite.test_prior_beats_zero_depth(ZeroCompleter())
    suite.test_prior_beats_zero_depth(build("completer", "interp"))
    suite.test_prior_beats_zero_depth(build("completer", "none"))     # declares gives_prior = False
    with pytest.raises(AssertionError, match="declares gives_prior = False"):
        suite.test_prior_beats_zero_depth(ConstantCompleter())
