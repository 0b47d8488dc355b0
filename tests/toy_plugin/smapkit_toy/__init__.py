"""A minimal third-party tracker: ground-truth poses, a keyframe every ``every`` frames."""
from dataclasses import dataclass

from smapkit.core.interfaces import MVSNet, PluginSpec, Tracker
from smapkit.core.types import Keyframe, Observations, TrackingResult


@dataclass
class ToyConfig:
    every: int = 5  # make every N-th frame a keyframe


class ToyTracker(Tracker):
    reads_ground_truth = True  # declared to smapkit.testing: it reports the ground-truth poses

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


@dataclass
class FlakyConfig:
    fail_on: str = ""  # keyframe ids (comma-separated) on which predict raises; "all" for every one
    delay_s: float = 0.0  # sleep this long per keyframe (a slow network: mapping falls behind)


class FlakyMVS(MVSNet):
    """A third-party MVS returning the completer's prior (it reads no ground truth), that
    raises on the keyframes named in ``fail_on`` (tests of the fault policy through the
    command line)."""

    claims_accuracy = False  # declared to smapkit.testing: the prior passed through

    def __init__(self, config: FlakyConfig):
        self.fail_on = {s.strip() for s in str(config.fail_on).split(",") if s.strip()}
        self.delay_s = config.delay_s

    def predict(self, window, prior):
        import numpy as np

        from smapkit.core.types import DepthPrediction

        import time

        time.sleep(self.delay_s)
        ref = window.reference
        if "all" in self.fail_on or str(ref.keyframe_id) in self.fail_on:
            raise RuntimeError(f"toy_flaky cannot see keyframe {ref.keyframe_id}")
        return DepthPrediction(np.asarray(prior.depth, np.float32))


FLAKY_SPEC = PluginSpec(name="toy_flaky", config=FlakyConfig, description="prior pass-through MVS that fails on "
                        "chosen keyframes (tests)", target=FlakyMVS)
