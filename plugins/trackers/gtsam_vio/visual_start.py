"""Poses before the visual-inertial start (``tracker.visual_start``).

Until ``gtsam_vio`` has a metric, gravity-aligned window (a moving start waits for
``init_min_span_s`` of motion and for the scale to be observable), a visual-only tracker
(``gtsam_vo``'s machinery: structure from motion over a 1 s window, then a sliding window of
keyframes) runs on the same KLT tracks and poses the frames up to scale. Those poses are
reported ``ok`` at once, in the visual start's own frame (its scale: median scene depth
``vo_scene_depth``), so the live trajectory begins about a second in.

When the visual-inertial start succeeds, a similarity (rotation, translation, scale) is fitted
between the visual start's camera poses and the start window's optimised ones at the frames
both posed (:func:`.poses.similarity_from_poses`), and every frame the visual start posed is
reported again in ``TrackingResult.recovered`` in the metric frame; a later history
refinement re-poses those of its span as before. The visual start's poses never reach the map:
keyframes are made by the visual-inertial tracker only.

A visual-start pose that cannot be expressed in the metric frame is taken back (reported
again ``ok=False``), so that ``trajectory.txt`` only holds metric poses: those of an earlier
segment when the visual start re-initialised, all of them when the fit fails or the run ends
before the visual-inertial start, and any that would fall out of the tracker's reach
(``Tracker.recovers_frames``) before the start.
"""
from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import replace

import numpy as np

from smapkit.core.interfaces import KeyframeMap
from smapkit.core.types import Frame, SensorRig, TrackingResult

from .frontend import FrameTracks
from .poses import similarity_from_poses, similarity_moved

log = logging.getLogger("smapkit_plugins.trackers.gtsam_vio.tracker")


def by_frame(*results: TrackingResult) -> list[TrackingResult]:
    """One result a frame, in frame order (a later one replaces an earlier one of its frame):
    the shape of ``TrackingResult.recovered``."""
    merged = {r.frame_index: r for r in results}
    return [merged[i] for i in sorted(merged)]


class SharedTracks:
    """The visual start's frontend: the tracks the visual-inertial frontend made of this frame,
    less those the visual start's backend dropped as outliers (the shared frontend keeps
    tracking them for the visual-inertial start)."""

    def __init__(self) -> None:
        self.tracks: FrameTracks | None = None
        self.dropped: set[int] = set()

    def process(self, image, prev_R_cur=None) -> FrameTracks:
        tracks = self.tracks
        if not self.dropped or not len(tracks):
            return tracks
        keep = ~np.isin(tracks.ids, np.fromiter(self.dropped, np.int64, len(self.dropped)))
        self.dropped &= set(tracks.ids.tolist())      # ids never come back once a track ends
        return replace(tracks, ids=tracks.ids[keep], uv=tracks.uv[keep], tracked=int(keep.sum()))

    def drop(self, ids) -> None:
        self.dropped.update(int(i) for i in ids)

    def reset(self) -> None:
        self.dropped = set()


class VisualStart:
    """Up-to-scale poses until the visual-inertial start (see the module docstring)."""

    def __init__(self, config, rig: SensorRig, reach: int) -> None:
        """``config``: the visual-inertial tracker's :class:`.config.GtsamVioConfig`; ``reach``:
        how many frames back a result may re-pose (its ``recovers_frames``)."""
        from .config import GtsamVoConfig
        from .tracker import GtsamVioTracker

        vo = GtsamVoConfig(backend=replace(config.backend, window=int(config.visual_start_window)),
                           map_keyframe_distance=1e9, max_frame_gap_s=config.max_frame_gap_s,
                           min_ray_angle_deg=config.visual_start_min_ray_angle_deg,
                           vo_scene_depth=config.vo_scene_depth)
        self.tracker = GtsamVioTracker(vo)
        self.tracker.start(rig, KeyframeMap())       # a map of its own: nothing reaches the run's
        self.tracker.name = "gtsam_vio (visual start)"
        self.frontend = SharedTracks()
        self.tracker.frontend = self.frontend
        self.reach = max(1, int(reach) - 1)
        self.poses: OrderedDict[int, tuple[int, np.ndarray, int]] = OrderedDict()   # index -> (ts, pose, segment)

    def track(self, frame: Frame, tracks: FrameTracks) -> TrackingResult:
        """The visual start's result for ``frame`` (its tracks: the shared frontend's), with
        the poses about to leave the reach taken back in ``recovered``."""
        self.frontend.tracks = tracks
        res = self.tracker.track(frame)
        back = []
        while self.poses and frame.index - next(iter(self.poses)) >= self.reach:
            index, (ts, pose, _) = self.poses.popitem(last=False)
            back.append(TrackingResult(index, ts, pose, ok=False))
        if res.ok:
            self.poses[frame.index] = (frame.timestamp_ns, np.array(res.world_T_cam), self.segment)
        return TrackingResult(frame.index, frame.timestamp_ns, res.world_T_cam, ok=res.ok, recovered=tuple(back))

    @property
    def segment(self) -> int:
        return int(self.tracker.counts.get("initialisations", 0))

    def in_metric_frame(self, anchors: dict[int, np.ndarray], max_residual: float) -> list[TrackingResult]:
        """Every pose still held, in the frame of ``anchors`` (frame index -> metric
        ``world_T_cam``, the start window's keyframes): the poses of the visual start's current
        segment moved by the similarity fitted at the shared frames, oldest first; the others,
        and all of them when fewer than 3 frames are shared or the fit's position residual
        exceeds ``max_residual`` of the anchors' spread, taken back (``ok=False``)."""
        current = {i: p for i, (_, p, seg) in self.poses.items() if seg == self.segment}
        shared = sorted(set(current) & set(anchors))
        fit = None
        if len(shared) >= 3:
            fit = similarity_from_poses(np.stack([current[i] for i in shared]), np.stack([anchors[i] for i in shared]))
        log.debug("visual start: %d shared frames, fit %s", len(shared),
                  None if fit is None else f"scale {fit[2]:.4f}, residual {fit[3]:.3f}")
        if fit is not None and fit[3] > max_residual:
            log.warning("tracker=gtsam_vio: the visual start's poses do not fit the start window (residual %.0f %% "
                        "of its extent); %d frames are reported not ok", 100 * fit[3], len(self.poses))
            fit = None
        out = []
        for index, (ts, pose, seg) in self.poses.items():
            if fit is not None and seg == self.segment:
                out.append(TrackingResult(index, ts, similarity_moved(pose, *fit[:3]), ok=True))
            else:
                out.append(TrackingResult(index, ts, pose, ok=False))
        self.poses.clear()
        return out

    def taken_back_all(self) -> list[TrackingResult]:
        """Every pose still held, reported not ok (no metric start came)."""
        out = [TrackingResult(i, ts, pose, ok=False) for i, (ts, pose, _) in self.poses.items()]
        self.poses.clear()
        return out


class VisualStartMixin:
    """The visual start's part of :class:`.tracker.GtsamVioTracker` (its state lives there:
    ``visual``, the :class:`VisualStart` until the first visual-inertial start)."""

    def _with_visual_start(self, res: TrackingResult, visual: TrackingResult) -> TrackingResult:
        """The result of a frame before the visual-inertial start: ``res`` (the visual-inertial
        tracker's) or, while that is not ok, the visual start's pose ``visual``; at the start
        itself, the visual start's poses again in the metric frame (``recovered``)."""
        counts = self.counts
        taken_back = list(visual.recovered)
        if res.ok:
            anchors = getattr(self, "_start_anchors", {})
            moved = [r for r in self.visual.in_metric_frame(anchors, self.config.visual_start_max_residual)
                     if r.frame_index < res.frame_index]
            self.visual = None
            moved = [replace(r, world_T_cam=np.array(anchors[r.frame_index])) if r.ok and r.frame_index in anchors
                     else r for r in moved]
            posed = {r.frame_index for r in moved if r.ok}
            # the start window's frames stay unposed for a history refinement (interpolated
            # between its keyframes: ATE 3.41 cm on the tuning sequence 1e, against 4.85 with
            # these poses moved along): it does not count them as recovered from not ok
            self.visual_posed = posed & {i for i, _, _, p in self.posed if p is None}
            taken_back += [r for r in moved if not r.ok]
            log.info("tracker=%s: the visual start's %d poses moved into the metric frame, %d taken back",
                     self.name, len(posed), len(taken_back))
            res = replace(res, recovered=tuple(by_frame(*taken_back, *moved, *res.recovered)))
        elif visual.ok:
            counts["frames_not_ok"] -= 1          # counted by the visual-inertial tracker's result
            counts["visual_start_frames"] += 1
            if counts["visual_start_at_frame"] < 0:
                counts["visual_start_at_frame"] = int(visual.frame_index)
            res = replace(res, world_T_cam=np.array(visual.world_T_cam), ok=True, recovered=tuple(taken_back))
        else:
            res = replace(res, recovered=tuple(taken_back) + tuple(res.recovered))
        counts["frames_not_ok"] += len(taken_back)
        counts["visual_start_taken_back"] += len(taken_back)
        return res

    def _visual_start_flush(self) -> list[TrackingResult]:
        """At the end of a run that never started: the visual start's poses taken back."""
        if getattr(self, "visual", None) is None:
            return []
        out = self.visual.taken_back_all()
        self.visual = None
        self.counts["frames_not_ok"] += len(out)
        self.counts["visual_start_taken_back"] += len(out)
        return out

