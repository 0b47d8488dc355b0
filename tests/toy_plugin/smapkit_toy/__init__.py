"""A minimal third-party tracker: ground-truth poses, a keyframe every ``every`` frames."""
from dataclasses import dataclass

from smapkit.interfaces import PluginSpec, Tracker
from smapkit.types import Keyframe, Observations, TrackingResult


@dataclass
class ToyConfig:
    every: int = 5  # make every N-th frame a keyframe


class ToyTracker(Tracker):
    def __init__(self, config: ToyConfig):
        self.config = config
        self.count = 0

    def track(self, frame):
        pose = frame.gt_world_T_cam
        keyframe = None
        if frame.index % self.config.every == 0:
            keyframe = Keyframe(self.count, frame.index, frame.timestamp_ns, frame.image, frame.camera,
                                pose, Observations.empty(), frame.gt_depth, frame.gt_world_T_cam)
            self.keyframe_map.add(keyframe)
            self.count += 1
        return TrackingResult(frame.index, frame.timestamp_ns, pose, True, keyframe)


SPEC = PluginSpec(name="toy", config=ToyConfig, description="toy tracker (tests)", target=ToyTracker)
