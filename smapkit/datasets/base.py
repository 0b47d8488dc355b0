"""Shared helpers of the dataset loaders, and the bad-input policy they all follow.

Every loader is a :class:`smapkit.core.interfaces.Dataset` built as ``Loader(config)``. It reads
its index files and calibration when it is built (so a bad dataset fails at once) and loads
images and depth maps lazily, one frame at a time, in ``__iter__``.

Stream conventions
------------------
- ``start``, ``stride``, ``max_frames`` select ``frames[start::stride][:max_frames]``.
- ``Frame.index`` counts the frames actually yielded (0, 1, 2, ...).
- ``Frame.imu`` holds the IMU samples with ``prev_ts < t <= ts``, where ``prev_ts`` is the
  timestamp of the previously *yielded* frame (so with ``stride > 1`` or a skipped frame no
  sample is lost). The first yielded frame gets no samples: the stream starts at it.
- ``Frame.gt_world_T_cam`` is the camera-to-world pose of the camera, interpolated to the
  frame time (linear position, slerp rotation) when the ground truth is a time series; it is
  None outside the ground truth's coverage or across a gap longer than the loader's
  ``groundtruth_max_gap_s`` (that is not counted as a skip).
- ``groundtruth_trajectory()`` gives the ground-truth camera poses at the selected frames'
  timestamps (frames without ground truth left out), so estimates associate exactly.

Bad-input policy
----------------
Each problem either raises :class:`smapkit.core.errors.DataError` naming the file (and line), or
is a documented skip: counted in ``dataset.skipped`` (reason -> count) and logged with
``logging.warning`` once per reason.

==============================================================  =================================
problem                                                         outcome
==============================================================  =================================
dataset path missing or not a folder                            DataError with the expected layout
calibration file missing, unreadable or lacking a field         DataError
row with too few columns, an empty field or a non-number        DataError (file:line)
... unless it is the file's last row (an interrupted write)     skip the row, count
timestamps that decrease                                        DataError (file:line)
a timestamp repeated                                            skip the repeat (keep the first)
NaN / inf in an IMU or ground-truth row                         skip the row, count
image listed in an index but the file is missing                skip the frame, count (at build)
image present but unreadable (corrupt)                          skip the frame, count (during
                                                                iteration: the stream then yields
                                                                fewer than ``len()`` frames)
image not 8-bit, or of a size other than the calibration's      DataError
depth map missing or unreadable, or no depth within the         keep the frame without depth,
association tolerance (TUM, ETH3D)                              count
depth map not 16-bit                                            DataError
depth map in plainly wrong units                                DataError (first map, at build)
per-frame pose file missing or holding inf / NaN (ScanNet,      skip the frame, count
7-Scenes)
poses.txt with a non-rigid pose, or not one pose per image      DataError (file:line)
rotation (pose file, calibration, quaternion) off orthonormal   repaired to the nearest rotation,
by at most 1e-2                                                 reported once (:class:`~.poses.RotationCheck`)
... by more, or a reflection                                    DataError (file[:line])
poses that look world-to-camera (folder loader)                 DataError (see folder.py)
==============================================================  =================================

A run reads only its keyframes' depth maps (``iter_frames(gt_depth=False)``, then
``gt_depth_at``; docs/architecture.md), so there only their unreadable ones are counted.

Depth from another camera than the colour one (7-Scenes, a folder with ``K_depth.txt``) is
resampled into the colour camera (:class:`~.depth.DepthToColour`), so ``Frame.gt_depth`` always lies
on ``Frame.camera``'s grid; ``dataset.depth_camera`` names the sensor's own camera.

The selection ``start``/``stride``/``max_frames`` applies to the frames as listed, before
frames with missing files are dropped, so ``start`` always means the same frame.

Depth units are checked on the first depth map when the dataset is built (:mod:`.depth`): the median of its
valid pixels, converted with the loader's scale, must lie in [0.1, 10] m, which holds for
indoor RGB-D data. TUM-style 1/5000 m read as millimetres grows 5x (a scene with a median
beyond 2 m is caught); millimetres read as 1/5000 m shrink 5x (caught only below 0.5 m).
``check_depth_units=false`` turns the check off.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Optional, Sequence

import numpy as np
from omegaconf import MISSING

from smapkit.core.errors import DataError, SmapkitError
from smapkit.core.interfaces import Dataset
from smapkit.core.types import Frame, PinholeCamera, SensorRig
from smapkit.datasets.depth import DepthToColour, read_depth
from smapkit.datasets.images import Undistorter, read_image

if TYPE_CHECKING:   # imu.py reads tables, which need this module's SkipCounter
    from smapkit.datasets.imu import ImuStream

log = logging.getLogger("smapkit.datasets")


@dataclass
class DatasetConfig:
    """Fields every loader has."""

    path: str = MISSING                # dataset folder
    start: int = 0                     # first frame to use (index into the full stream)
    stride: int = 1                    # use every stride-th frame
    max_frames: Optional[int] = None   # stop after this many frames (None: all)


def as_config(config, cls: type):
    """``config`` as an instance of the dataclass ``cls`` (accepts a DictConfig or dict too)."""
    if isinstance(config, cls):
        return config
    from omegaconf import OmegaConf

    if config is None:
        config = {}
    merged = OmegaConf.merge(OmegaConf.structured(cls), config)
    # to_container keeps a missing mandatory value as "???", which dataset_root reports
    return cls(**OmegaConf.to_container(merged, resolve=True, throw_on_missing=False))


def dataset_root(config: DatasetConfig, layout: str) -> Path:
    """The existing dataset folder of ``config.path``; DataError naming ``layout`` otherwise."""
    text = str(config.path) if config.path is not None else ""
    if text in ("", MISSING):
        raise DataError("<dataset.path>", f"no dataset path given; set dataset.path=/path/to/data "
                                          f"(expected layout: {layout})")
    root = Path(text).expanduser()
    if not root.is_dir():
        raise DataError(root, f"dataset folder not found; expected layout: {layout}")
    return root


def require_file(path: Path, what: str) -> Path:
    """``path`` if it is a file; DataError saying ``what`` it should be otherwise."""
    if not path.is_file():
        raise DataError(path, f"missing {what}")
    return path


def select_frames(items: Sequence, config: DatasetConfig) -> list:
    """``items[start::stride][:max_frames]`` with the config checked."""
    if config.start < 0 or config.stride < 1 or (config.max_frames is not None and config.max_frames < 0):
        raise SmapkitError(f"dataset: need start >= 0, stride >= 1, max_frames >= 0 or None; got "
                           f"start={config.start} stride={config.stride} max_frames={config.max_frames}")
    chosen = list(items[config.start::config.stride])
    return chosen if config.max_frames is None else chosen[:config.max_frames]


class SkipCounter:
    """Counts documented skips by reason and warns once per reason."""

    def __init__(self, dataset_name: str) -> None:
        self.dataset_name = dataset_name
        self.counts: dict[str, int] = {}

    def add(self, reason: str, where: str | Path, count: int = 1) -> None:
        if count <= 0:
            return
        if reason not in self.counts:
            log.warning("%s: skipping %s (first: %s); further ones are only counted in "
                        "dataset.skipped", self.dataset_name, reason, where)
        self.counts[reason] = self.counts.get(reason, 0) + count


# ----------------------------------------------------------------------------- the stream

@dataclass
class FrameRecord:
    """What a loader knows about one frame before it is loaded."""

    timestamp_ns: int
    image_path: Path
    depth_path: Optional[Path] = None
    gt_world_T_cam: Optional[np.ndarray] = None


class RecordDataset(Dataset):
    """A dataset given as frame records; subclasses fill the attributes in ``__init__``.

    Attributes a subclass sets: ``_rig``, ``_records`` (already selected by start/stride/
    max_frames), ``skips``, and optionally ``imu`` (:class:`ImuStream`), ``undistorter``,
    ``depth_scale`` (metres per unit), ``depth_invalid``, ``depth_max_m``, ``undistort_depth``
    (False when the depth maps already lie on the undistorted image grid), ``depth_camera``
    (the undistorted camera the depth maps were taken with when it is not the colour one:
    they are resampled into it with :class:`DepthToColour`).
    Override :meth:`_load_image` / :meth:`_load_depth` for anything unusual (resizing, registration).
    """

    name = "dataset"

    def _init_stream(self, rig: SensorRig, records: list[FrameRecord], skips: SkipCounter, *,
                     imu: Optional[ImuStream] = None, undistorter: Optional[Undistorter] = None,
                     depth_scale: float = 1e-3, depth_invalid: Optional[int] = None,
                     depth_max_m: Optional[float] = None, undistort_depth: bool = True,
                     depth_camera: Optional[PinholeCamera] = None) -> None:
        self._rig = rig
        self._depth_camera = depth_camera if depth_camera is not None else rig.camera
        self._to_colour = (DepthToColour(self._depth_camera, rig.camera)
                           if self._depth_camera != rig.camera else None)
        self._records = records
        self.skips = skips
        self.imu = imu
        self.undistorter = undistorter
        self.depth_scale = depth_scale
        self.depth_invalid = depth_invalid
        self.depth_max_m = depth_max_m
        self.undistort_depth = undistort_depth
        self._unreadable: set[Path] = set()

    @property
    def rig(self) -> SensorRig:
        return self._rig

    @property
    def depth_camera(self) -> PinholeCamera:
        """The camera the depth maps were taken with (``rig.camera`` unless the loader says
        otherwise); frames carry their depth resampled into ``rig.camera``."""
        return getattr(self, "_depth_camera", self._rig.camera)

    @property
    def records(self) -> list[FrameRecord]:
        """The selected frames' records (timestamps, files, ground-truth poses)."""
        return self._records

    def __len__(self) -> int:
        return len(self._records)

    @property
    def skipped(self) -> dict[str, int]:
        return dict(self.skips.counts)

    def groundtruth_trajectory(self) -> tuple[np.ndarray, np.ndarray] | None:
        have = [r for r in self._records if r.gt_world_T_cam is not None]
        if not have:
            return None
        return (np.array([r.timestamp_ns for r in have], np.int64),
                np.stack([r.gt_world_T_cam for r in have]))

    def _check_size(self, array: np.ndarray, path: Path, what: str,
                    camera: Optional[PinholeCamera] = None) -> None:
        cam = camera if camera is not None else self._rig.camera
        if array.shape[:2] != (cam.height, cam.width):
            raise DataError(path, f"{what} is {array.shape[1]}x{array.shape[0]} but the calibration "
                                  f"says {cam.width}x{cam.height}")

    def _load(self, record: FrameRecord) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """(image, depth) of one record, undistorted; image None when unreadable (its depth
        then unread)."""
        image = self._load_image(record)
        return (None, None) if image is None else (image, self._load_depth(record))

    def _load_image(self, record: FrameRecord) -> Optional[np.ndarray]:
        """The record's image, undistorted; None when unreadable."""
        image = read_image(record.image_path)
        if image is None:
            return None
        self._check_size(image, record.image_path, "image")
        return self.undistorter.image(image) if self.undistorter is not None else image

    def _load_depth(self, record: FrameRecord) -> Optional[np.ndarray]:
        """The record's depth map on the undistorted colour camera's grid; None when it has
        none or it is unreadable (counted once)."""
        if record.depth_path is None:
            return None
        depth = read_depth(record.depth_path, self.depth_scale, self.depth_invalid)
        if depth is None:
            self._unreadable_depth(record.depth_path)
            return None
        self._check_size(depth, record.depth_path, "depth map", self.depth_camera)
        to_colour = getattr(self, "_to_colour", None)
        if self.undistorter is not None and self.undistort_depth and to_colour is None:
            depth = self.undistorter.depth(depth)
        return to_colour(depth) if to_colour is not None else depth

    def _unreadable_depth(self, path: Path) -> None:
        if path not in self._unreadable:
            self._unreadable.add(path)
            self.skips.add("unreadable depth map (frame kept without depth)", path)

    def _within_range(self, depth: Optional[np.ndarray]) -> Optional[np.ndarray]:
        """``depth`` with the pixels beyond ``depth_max_m`` set to 0 (invalid)."""
        if depth is None or self.depth_max_m is None:
            return depth
        return np.where(depth <= self.depth_max_m, depth, np.float32(0)).astype(np.float32)

    def load_record(self, record: FrameRecord) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """(image, depth) of one of :attr:`records`, as iteration yields them (random access,
        used by the training app); image None when unreadable."""
        image, depth = self._load(record)
        return image, self._within_range(depth) if image is not None else None

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(self, gt_depth: bool = True) -> Iterator[Frame]:
        """The stream; with ``gt_depth=False`` no depth map is read (:meth:`gt_depth_at`
        reads one on demand)."""
        camera = self._rig.camera
        index = 0
        prev_ns: Optional[int] = None
        for record in self._records:
            image = self._load_image(record)
            if image is None:
                if record.image_path not in self._unreadable:   # count once over repeated passes
                    self._unreadable.add(record.image_path)
                    self.skips.add("unreadable image (frame skipped)", record.image_path)
                continue
            depth = self._within_range(self._load_depth(record)) if gt_depth else None
            imu = self.imu.between(prev_ns, record.timestamp_ns) if (self.imu is not None and
                                                                      prev_ns is not None) else ()
            yield Frame(index=index, timestamp_ns=int(record.timestamp_ns), image=image, camera=camera,
                        imu=imu, gt_world_T_cam=None if record.gt_world_T_cam is None
                        else record.gt_world_T_cam.copy(), gt_depth=depth)
            prev_ns = record.timestamp_ns
            index += 1

    def gt_depth_at(self, timestamp_ns: int) -> Optional[np.ndarray]:
        """The depth map of the record at ``timestamp_ns`` as the stream gives it (None: no
        such record, no depth, or unreadable: counted)."""
        by_ts = getattr(self, "_record_at", None)
        if by_ts is None:
            by_ts = self._record_at = {int(r.timestamp_ns): r for r in self._records}
        record = by_ts.get(int(timestamp_ns))
        return None if record is None else self._within_range(self._load_depth(record))


def existing_images(records: list[FrameRecord], skips: SkipCounter) -> list[FrameRecord]:
    """``records`` whose image file exists; the others are counted as skipped."""
    kept = [r for r in records if r.image_path.is_file()]
    missing = [r for r in records if not r.image_path.is_file()]
    if missing:
        skips.add("image listed but missing (frame skipped)", missing[0].image_path, len(missing))
    return kept


def drop_missing_depth(records: list[FrameRecord], skips: SkipCounter) -> None:
    """Clear depth paths whose file is missing (counted)."""
    missing = [r for r in records if r.depth_path is not None and not r.depth_path.is_file()]
    if missing:
        skips.add("depth map missing (frame kept without depth)", missing[0].depth_path, len(missing))
        for r in missing:
            r.depth_path = None
