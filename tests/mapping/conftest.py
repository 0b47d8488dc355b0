"""Test stages shared by the mapping tests."""
from __future__ import annotations

from smapkit_plugins.trackers.groundtruth import GroundTruthTracker


class GrowsAtTheEnd(GroundTruthTracker):
    """Ground-truth tracking whose flush (after the last frame) moves every map keyframe 10 %
    away from the first, as a history refinement correcting the scale would."""

    def flush(self):
        ids = self.keyframe_map.ids()
        origin = self.keyframe_map.get(ids[0]).world_T_cam[:3, 3].copy()
        for k in ids:
            T = self.keyframe_map.get(k).world_T_cam.copy()
            T[:3, 3] = origin + 1.1 * (T[:3, 3] - origin)
            self.keyframe_map.update_pose(k, T)
        return ()


class TruthOfItsOwn(GroundTruthTracker):
    """Ground-truth tracking from its own copy of the small sequence's frames, declared as a
    tracker that reads no ground truth: the pipeline hands it frames without any."""

    reads_ground_truth = False

    def track(self, frame):
        from smapkit.testing import small_sequence

        return super().track(small_sequence()[0][frame.index])
