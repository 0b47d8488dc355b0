"""The shared suites catch stubs: constant, pass-through and ground-truth-reading plugins fail
them, while a plugin that declares what it does not claim is checked for that instead."""
import numpy as np
import pytest

from smapkit.core.interfaces import DepthCompleter, Fuser, MVSNet, Tracker
from smapkit.testing import DepthCompleterSuite, FuserSuite, MVSNetSuite, TrackerSuite, build
from smapkit.core.types import DepthPrediction, DepthPrior, Keyframe, Mesh, Observations, TrackingResult


class IdentityTracker(Tracker):
    """Identity poses, a keyframe every 5 frames: the right shapes, no tracking."""

    claims_accuracy = True

    def __init__(self):
        self.count = 0

    def pose(self, frame):
        return np.eye(4)

    def track(self, frame):
        keyframe = None
        if frame.index % 5 == 0:
            keyframe = Keyframe(self.count, frame.index, frame.timestamp_ns, frame.image, frame.camera,
                                self.pose(frame), Observations.empty(), frame.gt_depth, frame.gt_world_T_cam)
            self.keyframe_map.add(keyframe)
            self.count += 1
        return TrackingResult(frame.index, frame.timestamp_ns, self.pose(frame), True, keyframe)


class GroundTruthPoseTracker(IdentityTracker):
    """Reports ``frame.gt_world_T_cam`` (identity without it) and does not declare it."""

    def pose(self, frame):
        return np.eye(4) if frame.gt_world_T_cam is None else frame.gt_world_T_cam


class ZeroCompleter(DepthCompleter):
    def complete(self, image, sparse_depth, camera):
        return DepthPrior(np.zeros(sparse_depth.shape, np.float32))


class ConstantCompleter(DepthCompleter):
    gives_prior = False  # declares no prior, but returns one

    def complete(self, image, sparse_depth, camera):
        return DepthPrior(np.ones(sparse_depth.shape, np.float32))


class MedianCompleter(DepthCompleter):
    """The median of the sparse points everywhere."""

    def complete(self, image, sparse_depth, camera):
        return DepthPrior(np.full(sparse_depth.shape, np.median(sparse_depth[sparse_depth > 0]), np.float32))


class MedianMVS(MVSNet):
    """The median of the prior everywhere."""

    def predict(self, window, prior):
        return DepthPrediction(np.full(prior.depth.shape, np.median(prior.depth), np.float32))


class DeclaredMedianMVS(MedianMVS):
    claims_accuracy = False  # declares a baseline made from the prior, but is worse than it


class PassThroughMVS(MVSNet):
    """The prior unchanged, without declaring it."""

    def predict(self, window, prior):
        return DepthPrediction(prior.depth.astype(np.float32))


class GroundTruthDepthMVS(PassThroughMVS):
    """The reference's ``gt_depth`` when it has one, else the prior."""

    def predict(self, window, prior):
        if window.reference.gt_depth is None:
            return super().predict(window, prior)
        return DepthPrediction(window.reference.gt_depth.astype(np.float32))


class EchoFuser(Fuser):
    """Renders the depth it was given at each pose back exactly; its mesh is ``mesh``."""

    def __init__(self, mesh):
        self.mesh, self.depth_at = mesh, []

    def integrate(self, depth, image, camera, world_T_cam, confidence=None):
        self.depth_at.append((world_T_cam, depth))

    def extract_mesh(self):
        return self.mesh

    def render_depth(self, camera, world_T_cam):
        return next(d for pose, d in self.depth_at if np.allclose(pose, world_T_cam))


def far_plane(n=20, offset_m=10.0):
    """A gray n x n grid of triangles 10 m below the room (2 (n-1)^2 triangles)."""
    u, v = np.meshgrid(np.linspace(-3, 3, n), np.linspace(-3, 3, n))
    vertices = np.stack([u.ravel(), v.ravel(), np.full(n * n, -offset_m)], axis=1)
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)).ravel()
    triangles = np.concatenate([np.stack([i, i + 1, i + n], 1), np.stack([i + 1, i + n + 1, i + n], 1)])
    return Mesh(vertices, triangles, np.full((n * n, 3), 0.5))


def test_an_identity_tracker_passes_the_shape_checks_but_fails_the_pose_check():
    suite = TrackerSuite()
    suite.test_one_pose_per_frame_and_keyframes_in_map(IdentityTracker())
    with pytest.raises(AssertionError, match="ATE"):
        suite.test_poses_lie_near_the_ground_truth(IdentityTracker())
    suite.test_poses_lie_near_the_ground_truth(build("tracker", "groundtruth"))  # the declared oracle passes


def test_a_tracker_reading_the_ground_truth_pose_gets_none_and_fails():
    with pytest.raises(AssertionError, match="ATE"):
        TrackerSuite().test_poses_lie_near_the_ground_truth(GroundTruthPoseTracker())


def test_a_zero_or_constant_median_completer_fails_unless_it_declares_no_prior():
    suite = DepthCompleterSuite()
    suite.test_prior_is_dense_float_depth_of_the_image_size(ZeroCompleter())
    for stub in (ZeroCompleter(), MedianCompleter()):
        with pytest.raises(AssertionError, match="constant median prior"):
            suite.test_prior_beats_a_constant_prior(stub)
    suite.test_prior_beats_a_constant_prior(build("completer", "interp"))
    suite.test_prior_beats_a_constant_prior(build("completer", "none"))     # declares gives_prior = False
    with pytest.raises(AssertionError, match="declares gives_prior = False"):
        suite.test_prior_beats_a_constant_prior(ConstantCompleter())


@pytest.mark.parametrize("stub", [MedianMVS, PassThroughMVS, GroundTruthDepthMVS])
def test_a_constant_pass_through_or_ground_truth_reading_mvs_does_not_beat_its_prior(stub):
    with pytest.raises(AssertionError, match="the prior's"):
        MVSNetSuite().test_depth_beats_the_prior_it_is_given(stub())


def test_a_declared_prior_baseline_must_be_no_worse_than_the_prior():
    suite = MVSNetSuite()
    suite.test_depth_beats_the_prior_it_is_given(build("mvs", "prior"))    # declares claims_accuracy = False
    with pytest.raises(AssertionError, match="declares claims_accuracy = False"):
        suite.test_depth_beats_the_prior_it_is_given(DeclaredMedianMVS())


@pytest.mark.parametrize("mesh", [far_plane(), Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))],
                         ids=["far", "empty"])
def test_a_fuser_rendering_its_input_back_fails_without_a_mesh_of_the_scene(mesh):
    with pytest.raises(AssertionError):
        FuserSuite().test_fused_ground_truth_depth_gives_a_coloured_surface(EchoFuser(mesh))
