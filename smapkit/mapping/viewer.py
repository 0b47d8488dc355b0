"""Live 3D view of a run with rerun (``pip install smapkit[viewer]``), and the run's observers.

``viewer=rerun`` logs, on the ``sensor_time`` timeline:

==================================  ===========================================================
entity                              what
==================================  ===========================================================
``world/camera``                    the tracked camera (Transform3D + Pinhole frustum)
``world/camera/image``              the current image (every ``image_every``-th frame)
``world/trajectory/estimate``       the estimated camera path
``world/trajectory/groundtruth``    the dataset's ground-truth path (static), when it has one
``world/landmarks``                 the sparse landmarks the keyframes observed
``world/keyframe``                  the latest mapped keyframe (Transform3D + Pinhole)
``world/keyframe/image``            its image
``world/keyframe/prior``            its completed sparse depth (the MVS prior), metres
``world/keyframe/mvs``              its MVS depth, metres
``world/mesh``                      the incrementally updated mesh (every ``pipeline.mesh_every``
                                    fusions or ``mesh_every_s`` seconds, from the mesher
                                    thread: smapkit.mapping.mesher; and the final one)
==================================  ===========================================================

Headless (the default) it writes ``recording.rrd`` into the run folder; ``rerun recording.rrd``
opens it later. ``viewer.spawn=true`` also opens a viewer window, ``viewer.connect=URL`` streams
to a viewer that is already running.
"""
from __future__ import annotations

import functools
import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import Dataset
from smapkit.core.progress import ProgressOptions, RunProgress

log = logging.getLogger(__name__)

VIEWERS = ("none", "rerun")


@dataclass
class ViewerOptions:
    """The live view (``viewer=rerun``; ``viewer=none`` is the default)."""

    name: str = "none"             # none | rerun
    save: bool = True              # write recording.rrd into the run folder
    spawn: bool = False            # also open a rerun viewer window (needs a display)
    connect: Optional[str] = None  # stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
    image_every: int = 5           # log every N-th frame's image (1: every frame)
    max_landmarks: int = 200_000   # keep at most this many landmark points in the view
    jpeg_quality: int = 85         # images are stored as JPEG of this quality (0: raw pixels)


def _guarded(hook):
    """A viewer hook whose failure turns the viewer off with one warning instead of stopping
    the mapping."""
    @functools.wraps(hook)
    def wrapper(self, *args):
        if self.broken:
            return None
        try:
            return hook(self, *args)
        except Exception as exc:
            self.broken = True
            log.warning("viewer: %s failed (%s: %s); the live view stops, the run goes on",
                        hook.__name__, type(exc).__name__, exc)
            return None
    return wrapper


def _time_kwargs(timestamp_ns: int) -> dict:
    """rerun time of a sensor timestamp: a date for epoch clocks (EuRoC), else a duration."""
    if timestamp_ns > 10**17:  # after 1973: an epoch clock
        return {"timestamp": np.datetime64(int(timestamp_ns), "ns")}
    return {"duration": np.timedelta64(int(timestamp_ns), "ns")}


class RerunViewer:
    """The rerun observer (see the module docs); also sees every frame and prior."""

    def __init__(self, options: ViewerOptions, output_dir: Path, dataset: Dataset) -> None:
        try:
            import rerun as rr
        except ImportError:
            raise SmapkitError("viewer=rerun needs the rerun SDK: pip install 'smapkit[viewer]' "
                               "(or pip install rerun-sdk)") from None
        self.rr = rr
        self.options = options
        self.broken = False
        self.rec = rr.RecordingStream("smapkit")
        sinks = []
        self.path = Path(output_dir) / "recording.rrd" if options.save else None
        if self.path is not None:
            sinks.append(rr.FileSink(str(self.path)))
        if options.spawn:
            rr.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        if options.connect:
            sinks.append(rr.GrpcSink(options.connect))
        if not sinks:
            raise SmapkitError("viewer=rerun with viewer.save=false needs viewer.spawn=true or "
                               "viewer.connect=URL")
        self.rec.set_sinks(*sinks)
        self.camera = dataset.rig.camera
        self._estimate: dict[int, np.ndarray] = {}   # frame index -> camera position, frames tracked ok
        self._landmarks: list[np.ndarray] = []
        self._landmark_count = 0
        self._frames = 0
        self._lock = threading.Lock()
        self._prior = threading.local()
        gravity = np.asarray(getattr(dataset.rig, "gravity_world", (0, 0, -9.81)), np.float64)
        if np.allclose(gravity / max(np.linalg.norm(gravity), 1e-9), [0, 0, -1], atol=1e-3):
            self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("world/camera", self._pinhole(self.camera), static=True)
        self.rec.log("world/keyframe", self._pinhole(self.camera), static=True)
        gt = dataset.groundtruth_trajectory()
        if gt is not None and len(gt[0]):
            self.rec.log("world/trajectory/groundtruth",
                         rr.LineStrips3D([gt[1][:, :3, 3]], colors=[[255, 150, 0]], radii=[0.005]), static=True)

    def _pinhole(self, camera):
        return self.rr.Pinhole(image_from_camera=camera.K, resolution=[camera.width, camera.height],
                               camera_xyz=self.rr.ViewCoordinates.RDF, image_plane_distance=0.2)

    def _transform(self, world_T_cam: np.ndarray):
        T = np.asarray(world_T_cam, np.float64)
        return self.rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])

    def _image(self, image: np.ndarray):
        """An image archetype, JPEG-compressed unless ``jpeg_quality`` is 0 (a long run's
        recording stays small)."""
        archetype = self.rr.Image(image)
        quality = int(self.options.jpeg_quality)
        return archetype.compress(jpeg_quality=quality) if quality > 0 else archetype

    def _time(self, timestamp_ns: int) -> None:
        self.rec.set_time("sensor_time", **_time_kwargs(timestamp_ns))  # thread-local in rerun

    # --- hooks -----------------------------------------------------------------------
    @_guarded
    def on_frame(self, frame) -> None:
        if self._frames % max(1, self.options.image_every) == 0:
            self._time(frame.timestamp_ns)
            self.rec.log("world/camera/image", self._image(frame.image))
        self._frames += 1

    @_guarded
    def on_tracked(self, result) -> None:
        self._time(result.timestamp_ns)
        self.rec.log("world/camera", self._transform(result.world_T_cam))
        for res in (*result.recovered, result):   # the path of trajectory.txt: frames tracked ok
            if res.ok:
                self._estimate[res.frame_index] = np.asarray(res.world_T_cam, np.float64)[:3, 3].copy()
            else:
                self._estimate.pop(res.frame_index, None)
        if result.recovered or len(self._estimate) % 10 == 1:
            self._log_estimate()

    def _log_estimate(self) -> None:
        if self._estimate:
            self.rec.log("world/trajectory/estimate",
                         self.rr.LineStrips3D([np.stack([self._estimate[i] for i in sorted(self._estimate)])],
                                              colors=[[40, 120, 255]],
                                              radii=[0.005]))

    @_guarded
    def on_prior(self, prior) -> None:
        """The completer's output for the keyframe whose :meth:`on_depth` follows (same thread)."""
        self._prior.value = prior

    @_guarded
    def on_depth(self, keyframe, prediction) -> None:
        """A keyframe through MVS: its pose, image, prior, MVS depth and landmarks."""
        from smapkit.core.geometry import transform_points

        rr = self.rr
        kf = keyframe
        self._time(kf.timestamp_ns)
        self.rec.log("world/keyframe", self._transform(kf.world_T_cam))
        self.rec.log("world/keyframe/image", self._image(kf.image))
        prior, self._prior.value = getattr(self._prior, "value", None), None
        if prior is not None:
            self.rec.log("world/keyframe/prior", rr.DepthImage(np.asarray(prior.depth, np.float32), meter=1.0))
        self.rec.log("world/keyframe/mvs", rr.DepthImage(np.asarray(prediction.depth, np.float32), meter=1.0))
        obs = kf.observations
        if len(obs):
            cam = kf.camera
            z = np.asarray(obs.depth, np.float64)
            uv = np.asarray(obs.uv, np.float64)
            points_cam = np.stack([(uv[:, 0] - cam.cx) / cam.fx * z, (uv[:, 1] - cam.cy) / cam.fy * z, z], 1)
            with self._lock:
                self._landmarks.append(transform_points(np.asarray(kf.world_T_cam, np.float64), points_cam))
                self._landmark_count += len(points_cam)
                while self._landmark_count > self.options.max_landmarks and len(self._landmarks) > 1:
                    self._landmark_count -= len(self._landmarks.pop(0))
                points = np.concatenate(self._landmarks)
            self.rec.log("world/landmarks", rr.Points3D(points, colors=[[230, 40, 40]], radii=[0.01]))

    @_guarded
    def on_mesh(self, mesh) -> None:
        if len(mesh.triangles) == 0:
            return
        colors = None
        if mesh.vertex_colors is not None:
            colors = np.clip(np.round(np.asarray(mesh.vertex_colors) * 255), 0, 255).astype(np.uint8)
        self.rec.log("world/mesh", self.rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                                                  triangle_indices=np.asarray(mesh.triangles, np.uint32),
                                                  vertex_colors=colors))

    def close(self, result=None) -> None:
        """Log the final mesh and path, and flush the recording."""
        if result is not None:
            if result.timestamps_ns:
                self._time(result.timestamps_ns[-1])
            self._log_estimate()
            if result.mesh is not None:
                self.on_mesh(result.mesh)
        self.rec.flush()
        self.rec.disconnect()
        if self.path is not None:
            log.info("rerun recording: %s (open it with `rerun %s`)", self.path, self.path)


class ObservedDataset(Dataset):
    """``dataset`` whose frames are also handed to ``on_frame`` as they are read."""

    def __init__(self, dataset: Dataset, on_frame) -> None:
        self._dataset = dataset
        self._on_frame = on_frame
        self.name = getattr(dataset, "name", "dataset")

    @property
    def rig(self):
        return self._dataset.rig

    def __len__(self) -> int:
        return len(self._dataset)

    def __iter__(self) -> Iterator:
        for frame in self._dataset:
            self._on_frame(frame)
            yield frame

    def groundtruth_trajectory(self):
        return self._dataset.groundtruth_trajectory()

    def groundtruth_points(self):
        return self._dataset.groundtruth_points()

    @property
    def skipped(self):
        return self._dataset.skipped

    def __getattr__(self, name):
        if name.startswith("__") or name == "_dataset":
            raise AttributeError(name)
        return getattr(self._dataset, name)


class ObservedCompleter:
    """A depth completer whose outputs are also handed to ``on_prior``."""

    def __init__(self, completer, on_prior) -> None:
        self._completer = completer
        self._on_prior = on_prior

    def complete(self, image, sparse_depth, camera):
        prior = self._completer.complete(image, sparse_depth, camera)
        self._on_prior(prior)
        return prior

    def __getattr__(self, name):
        if name.startswith("__") or name == "_completer":
            raise AttributeError(name)
        return getattr(self._completer, name)


class RunObservers:
    """Everything that watches a run: the progress report and the optional live view.

    Used by :func:`smapkit.mapping.runner.run`: ``dataset`` and :meth:`completer` wrap the run's
    dataset and completer (the viewer sees each frame and prior), ``observers`` go to the
    pipeline, :meth:`close` is called at the end.
    """

    def __init__(self, viewer: ViewerOptions, progress: ProgressOptions, output_dir: Path,
                 dataset: Dataset, max_frames: Optional[int] = None) -> None:
        if viewer.name not in VIEWERS:
            raise SmapkitError(f"unknown viewer '{viewer.name}'; available: {', '.join(VIEWERS)}")
        total = len(dataset)
        if max_frames is not None:
            total = min(total, int(max_frames))
        self.progress = RunProgress(total, progress)
        self.viewer = RerunViewer(viewer, output_dir, dataset) if viewer.name == "rerun" else None
        self.dataset = ObservedDataset(dataset, self.viewer.on_frame) if self.viewer else dataset
        self.observers = [self.progress] + ([self.viewer] if self.viewer else [])

    @property
    def wants_meshes(self) -> bool:
        """Whether an observer shows intermediate meshes (the progress report does not, so a
        run without a viewer skips the extra mesh extractions)."""
        return self.viewer is not None

    def completer(self, completer):
        """``completer``, whose priors the viewer also sees (unchanged without a viewer)."""
        return ObservedCompleter(completer, self.viewer.on_prior) if self.viewer else completer

    def close(self, result=None) -> None:
        self.progress.close()
        if self.viewer is not None:
            self.viewer.close(result)


def run_observers(cfg, output_dir: Path, dataset: Dataset) -> RunObservers:
    """The :class:`RunObservers` of a composed run config (its ``viewer`` and ``progress``)."""
    from omegaconf import OmegaConf

    def options(key: str, cls):
        node = cfg.get(key) if hasattr(cfg, "get") else None
        if node is None:
            return cls()
        return cls(**OmegaConf.to_container(node, resolve=True)) if not isinstance(node, cls) else node

    return RunObservers(options("viewer", ViewerOptions), options("progress", ProgressOptions),
                        output_dir, dataset, cfg.pipeline.get("max_frames"))
