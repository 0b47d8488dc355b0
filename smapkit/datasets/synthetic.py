"""The embedded synthetic visual-inertial sequence: the default dataset of a run.

It renders (once, then from a cache) a sequence of smapkit's procedural world with
:func:`smapkit.world.sequence.ensure_sequence` and reads it with the EuRoC loader, so frames
carry IMU samples, ground-truth poses, ground-truth depth (``depth0``), and
:meth:`groundtruth_points` the surface samples of ``pointcloud0``. The first run writes the
sequence (tens of seconds to minutes for the defaults), later runs reuse it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

from smapkit.datasets.euroc import EurocConfig, EurocDataset
from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import PluginSpec


@dataclass
class SyntheticConfig:
    """A synthetic sequence of smapkit's procedural indoor world (rendered once, then cached)."""

    scene_seed: int = 0                   # seed of the room
    trajectory_seed: int = 0              # seed of the camera path and the sensor noise
    difficulty: str = "easy"              # easy, medium or difficult (speed, angular rate)
    duration_s: float = 15.0              # seconds of camera frames
    width: int = 512                      # image width (px)
    height: int = 384                     # image height (px)
    fps: float = 20.0                     # camera rate; must divide the IMU's 200 Hz
    gray: bool = False                    # 8-bit gray images instead of RGB
    imu_noise: bool = True                # EuRoC-level IMU noise and bias random walks
    motion_blur: bool = False             # average renders over a 10 ms exposure
    distortion: str = ""                  # raw-image radial-tangential "k1 k2 p1 p2" (empty: none); frames are undistorted
    cache_dir: Optional[str] = None       # where sequences are cached (default $SMAPKIT_CACHE or ~/.cache/smapkit)
    start: int = 0                        # first frame to use
    stride: int = 1                       # use every stride-th frame
    max_frames: Optional[int] = None      # stop after this many frames (None: all)
    depth_max_m: Optional[float] = None   # ground-truth depth beyond this is set to 0


def sequence_config(config: SyntheticConfig):
    """The :class:`smapkit.world.sequence.SequenceConfig` of ``config``."""
    from smapkit.world.sequence import SequenceConfig

    try:
        distortion = tuple(float(v) for v in config.distortion.replace(",", " ").split())
    except ValueError:
        raise SmapkitError(f"dataset.distortion must be numbers 'k1 k2 p1 p2', got "
                           f"'{config.distortion}'") from None
    known = {f.name for f in dataclasses.fields(SequenceConfig)}
    values = {"scene_seed": config.scene_seed, "trajectory_seed": config.trajectory_seed,
              "difficulty": config.difficulty, "duration_s": config.duration_s, "width": config.width,
              "height": config.height, "fps": config.fps, "gray": config.gray,
              "imu_noise": config.imu_noise, "motion_blur": config.motion_blur,
              "distortion": distortion}
    return SequenceConfig(**{k: v for k, v in values.items() if k in known})


class SyntheticDataset(EurocDataset):
    """A cached synthetic sequence read through the EuRoC loader."""

    name = "synthetic"

    def __init__(self, config: SyntheticConfig) -> None:
        from smapkit.datasets.base import as_config
        from smapkit.world.sequence import ensure_sequence

        self.synthetic_config = cfg = as_config(config, SyntheticConfig)
        if cfg.difficulty not in ("easy", "medium", "difficult"):
            raise SmapkitError(f"dataset.difficulty must be easy, medium or difficult, not "
                               f"'{cfg.difficulty}'")
        self.sequence_path = ensure_sequence(sequence_config(cfg), cfg.cache_dir)
        super().__init__(EurocConfig(path=str(self.sequence_path), start=cfg.start, stride=cfg.stride,
                                     max_frames=cfg.max_frames, depth_max_m=cfg.depth_max_m))


SPEC = PluginSpec(name="synthetic", config=SyntheticConfig,
                  description="embedded synthetic indoor sequence (rendered once, cached), EuRoC layout",
                  target=SyntheticDataset)
