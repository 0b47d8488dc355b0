"""The history refinement of :class:`.tracker.GtsamVioTracker` (``tracker.refine_after_s``).

Once tracking runs, the tracker keeps every keyframe since the start (the start window's
included: tracks, latest state, frame) and every frame it posed. At ``refine_after_s``
seconds after the start, at a keyframe, :func:`.history.refine_history` solves all of them
in one visual-inertial batch; then

1. the sliding window is re-seeded from the batch: its keyframes at the batch's states, a
   prior on its oldest keyframe from the batch's marginal covariances, IMU factors
   preintegrated again with the new biases, and the batch's landmarks seen by two window
   keyframes with those views;
2. every frame since the history's first keyframe, as far back as ``recover_max_frames``, is
   reported again in ``TrackingResult.recovered``: keyframes at their batch poses, the frames
   between them moved as their keyframe moved since they were posed: the correction of the
   keyframe each was predicted from (its batch state against its state then), blended by
   time towards the next keyframe's (its batch state against its prediction). The window
   moves a keyframe after the frames that follow it were posed, so a correction from its
   latest state alone left those frames centimetres off (the default sequence's ATE 2.1 cm
   against 0.5 cm). Frames of the start window, never posed before, are interpolated
   between keyframes; frames posed otherwise (the visual start's) move with the correction
   of the keyframes' latest states, interpolated;
3. with ``refine_defer_map`` the keyframes made before the first refinement went to no map:
   they go now (at ``map_keyframe_distance``, their observations the batch's landmarks),
   in the recovered results; keyframes already in the map have their poses updated. With
   ``refine_early_depth`` they went to the map at once, provisional: they are settled now. With
   ``refine_map_start``, the second refinement (the only one when there is one) also maps the
   start window's keyframes (made before the start, never mapped), oldest first, before the
   deferred ones.

A failed batch (too few landmarks, a GTSAM error) changes nothing; deferred keyframes then go
to the map at their current poses.
"""
from __future__ import annotations

import logging
import time
from collections import deque

import numpy as np

from smapkit.core.types import Frame, Keyframe, Observations, TrackingResult

log = logging.getLogger("smapkit_plugins.trackers.gtsam_vio.tracker")


def scale_change_allowed(ratio: float, config, applied_before: bool) -> bool:
    """Whether a history batch that scales the history's end-to-end distance by ``ratio`` is
    applied: within ``refine_max_scale_change`` either way, or ``refine_max_later_scale_change``
    once an earlier batch has been applied (``config``: :class:`.config.GtsamVioConfig`)."""
    limit = config.refine_max_later_scale_change if applied_before else config.refine_max_scale_change
    return 1.0 / limit <= ratio <= limit


MAP_START_AT = 2
"""The refinement (1-based) that maps the start window's keyframes with ``refine_map_start``:
the first one's poses of the window are 1-2 % off in local scale."""


class RefineMixin:
    """History keeping and refinement (the state lives on the tracker)."""

    # ------------------------------------------------------------------ bookkeeping
    def _history_reset(self) -> None:
        self.history: list = []                  # KeyframeTracks since the start, oldest first
        self.hist_states: dict = {}              # kf id -> latest State
        self.hist_frames: dict = {}              # kf id -> Frame (the map insert of a deferred keyframe)
        self.hist_map: dict = {}                 # kf id -> map id
        self.deferred: list = []                 # kf ids held out of the map until a refinement
        self.provisional: list = getattr(self, "provisional", [])   # map ids to settle (refine_early_depth)
        self.posed: deque = deque(maxlen=max(1, int(self.config.recover_max_frames)))   # (index, ts, t, pose|None)
        # what a posed frame's pose was predicted from: frame index -> (kf id, that keyframe's
        # world_T_body then); and kf id -> (previous kf id, its predicted world_T_body)
        self.posed_ref: dict[int, tuple[int, np.ndarray]] = {}
        self.kf_predicted: dict[int, tuple[int, np.ndarray]] = {}
        self.start_t: int | None = None
        self.refinements = 0
        self.pending_recovered: list = getattr(self, "pending_recovered", [])   # survives a reset

    @property
    def _refining(self) -> bool:
        return self.inertial and bool(self.config.refine_after_s)

    def _defer_map(self) -> bool:
        cfg = self.config
        until = len(cfg.refine_after_s) if cfg.refine_defer_map_to_last else 1
        return self._refining and cfg.refine_defer_map and self.refinements < min(until, len(cfg.refine_after_s))

    def _history_start(self, window: list, t: int) -> None:
        """The start's keyframes ``[(KeyframeTracks, Frame), ...]`` (oldest first, its last one
        included) and the frames of the window, never posed."""
        if not self._refining:
            return
        self.start_t = t
        for k, frame in window:
            self._history_add(k, frame)
        first = self.history[0].t_ns if self.history else t
        for index, ts, ft in self.unposed:
            if first <= ft < t:
                self.posed.append((index, ts, ft, None))

    def _history_add(self, kf, frame: Frame) -> None:
        if not self._refining or self.start_t is None:
            return
        self.history.append(kf)
        self.hist_frames[kf.kf_id] = frame
        keep = int(self.config.refine_max_history_s * 1e9)
        while len(self.history) > 2 and self.history[0].t_ns < kf.t_ns - keep:
            old = self.history.pop(0)
            self.hist_states.pop(old.kf_id, None)
            self.hist_frames.pop(old.kf_id, None)
            self.hist_map.pop(old.kf_id, None)
            self.kf_predicted.pop(old.kf_id, None)
        for k in self.backend.window_kfs:
            if k in self.hist_frames:
                self.hist_states[k] = self.backend.state(k)

    def _history_predicted(self, kf_id: int, from_kf: int, world_T_body: np.ndarray) -> None:
        """Keyframe ``kf_id`` was predicted at ``world_T_body`` from keyframe ``from_kf``'s state,
        as the frames between them were (see :meth:`_recover_history`)."""
        if self._refining and self.start_t is not None:
            self.kf_predicted[kf_id] = (from_kf, np.array(world_T_body, np.float64))

    def _history_posed(self, res: TrackingResult, t: int, live: bool = False) -> TrackingResult:
        """Remember what was posed (``live``: predicted from the newest keyframe's state, which
        is remembered with it); attach recovered results waiting for a result."""
        if self._refining and self.start_t is not None:
            if live and res.ok and self.kf_state is not None and self.last_kf is not None:
                self.posed_ref[res.frame_index] = (self.last_kf.kf_id, np.array(self.kf_state.world_T_body))
                if len(self.posed_ref) > 2 * self.posed.maxlen:
                    keep = {i for i, _, _, _ in self.posed} | {res.frame_index}
                    self.posed_ref = {i: r for i, r in self.posed_ref.items() if i in keep}
            known = {i for i, _, _, _ in self.posed} if res.recovered else set()
            for r in res.recovered:      # frames posed again are already there, at their new poses
                if r.ok and r.frame_index not in known:
                    self.posed.append((r.frame_index, r.timestamp_ns, r.timestamp_ns + self.td_ns, r.world_T_cam))
            if res.ok:
                self.posed.append((res.frame_index, res.timestamp_ns, t, res.world_T_cam))
        if self.pending_recovered:
            from dataclasses import replace
            res = replace(res, recovered=tuple(self.pending_recovered) + tuple(res.recovered))
            self.pending_recovered = []
        return res

    def _history_lost(self) -> None:
        """Before a reset: deferred keyframes go to the map at their current poses, and
        provisional ones are settled there."""
        if getattr(self, "deferred", None):
            self.pending_recovered.extend(self._flush_deferred())
        self.deferred = []
        self._settle()

    def _settle(self) -> None:
        """The provisional map keyframes (``refine_early_depth``) have their poses: fuse them."""
        if getattr(self, "provisional", None):
            self.keyframe_map.settle(self.provisional)
            self.provisional = []

    def flush(self) -> tuple[TrackingResult, ...]:
        """After the last frame (:class:`~smapkit.core.capabilities.FlushingTracker`): keyframes
        still held for a refinement that never came (a run too short for ``refine_after_s``)
        go to the map at their latest poses, with results pending from a reset."""
        deferred = getattr(self, "deferred", None)     # absent when start() disabled the tracker
        if deferred:
            for k in self.backend.window_kfs:
                if k in self.hist_frames:
                    self.hist_states[k] = self.backend.state(k)
        out = list(getattr(self, "pending_recovered", [])) + (self._flush_deferred() if deferred else [])
        self.pending_recovered = []
        taken_back = self._visual_start_flush()
        if taken_back:
            from .visual_start import by_frame
            out = by_frame(*taken_back, *out)
        self._settle()
        if out:
            log.info("tracker=%s: the run ended before the history refinement: %d held-back keyframes mapped "
                     "at their current poses", self.name, sum(r.keyframe is not None for r in out))
        return tuple(out)

    def _defer(self, frame: Frame, kf) -> None:
        self.deferred.append(kf.kf_id)
        self.hist_frames.setdefault(kf.kf_id, frame)

    def _flush_deferred(self, states=None, points=None, views=None) -> list[TrackingResult]:
        """Map the deferred keyframes (batch poses and landmarks when given)."""
        out = []
        for k in self.deferred:
            frame = self.hist_frames.get(k)
            st = (states or {}).get(k) or self.hist_states.get(k)
            if frame is None or st is None:
                continue
            pose = st.world_T_body @ self.imu_T_cam
            kfm = self._map_batch_keyframe(frame, k, pose, points or {}, views or {})
            if kfm is not None:
                out.append(TrackingResult(frame.index, frame.timestamp_ns, pose.copy(), ok=True, keyframe=kfm))
        self.deferred = []
        return out

    def _map_batch_keyframe(self, frame: Frame, kf_id: int, world_T_cam: np.ndarray, points, views):
        from smapkit.core.geometry import pose_distance

        d = self.config.map_keyframe_distance
        if self.last_map_pose is not None and d > 0 and \
                pose_distance(np.linalg.inv(self.last_map_pose) @ world_T_cam)[0] < d:
            return None
        c_T_w = np.linalg.inv(world_T_cam)
        lids, uvs, depth, err = [], [], [], []
        for tid, vs in views.items():
            uv = vs.get(kf_id)
            if uv is None:
                continue
            p = c_T_w[:3, :3] @ points[tid] + c_T_w[:3, 3]
            if p[2] <= 0:
                continue
            proj = self.K[:2, :2] @ (p[:2] / p[2]) + self.K[:2, 2]
            lids.append(tid)
            uvs.append(uv)
            depth.append(p[2])
            err.append(np.linalg.norm(proj - uv))
        obs = Observations(np.asarray(uvs, np.float32).reshape(-1, 2), np.asarray(depth, np.float32),
                           np.asarray(err, np.float32), np.asarray(lids, np.int64)) if lids else Observations.empty()
        map_id = self.next_map_id
        self.next_map_id += 1
        keyframe = Keyframe(map_id, frame.index, frame.timestamp_ns, frame.image, frame.camera,
                            np.array(world_T_cam, np.float64), obs)
        self.keyframe_map.add(keyframe)
        self.hist_map[kf_id] = map_id
        if kf_id in self.backend.window_kfs:
            self.map_kfs[kf_id] = map_id
        self.last_map_pose = np.array(world_T_cam, np.float64)
        self.counts["map_keyframes"] += 1
        return keyframe

    # ------------------------------------------------------------------ refinement
    def _refine_due(self, t: int) -> bool:
        at = self.config.refine_after_s
        return self._refining and self.start_t is not None and self.refinements < len(at) and self.history and \
            (t - self.start_t) * 1e-9 >= float(at[self.refinements]) and \
            (t - self.history[0].t_ns) * 1e-9 >= self.config.refine_min_history_s

    def _refine(self, frame: Frame, kf) -> list[TrackingResult]:
        """Run the history batch at keyframe ``kf`` (the newest, just solved); returns the
        recovered results (oldest first) and leaves the window re-seeded."""
        from .history import refine_history

        cfg = self.config
        self.refinements += 1
        t0 = time.perf_counter()
        for k in self.backend.window_kfs:
            if k in self.hist_frames:
                self.hist_states[k] = self.backend.state(k)
        kfs = [k for k in self.history if k.kf_id in self.hist_states]
        window = [k for k in self.backend.window_kfs if k in self.hist_states]
        res = None
        if len(kfs) >= 3 and window:
            try:
                res = refine_history(kfs, self.hist_states, self.imu, self.pim_params, self.K, self.imu_T_cam,
                                     self.backend.pixel_noise, min_views=cfg.refine_min_views,
                                     min_ray_deg=cfg.min_ray_angle_deg, outlier_px=self.backend.cfg.outlier_px,
                                     accel_bias_sigma=cfg.init_accel_bias_sigma, iterations=cfg.refine_iterations,
                                     scales=cfg.refine_scales, marginal_kf=window[0], min_depth=cfg.min_depth_m,
                                     max_depth=cfg.max_depth_m,
                                     diagonal_damping=self.backend.cfg.lm_diagonal_damping,
                                     tolerance=cfg.refine_tolerance)
            except RuntimeError as exc:
                log.warning("tracker=%s: history refinement failed (%s)", self.name, str(exc).splitlines()[0])
        self.timing_ms.setdefault("refinement", []).append((time.perf_counter() - t0) * 1e3)
        if res is None:
            self.counts["refinement_failures"] = self.counts.get("refinement_failures", 0) + 1
            self._settle()
            return self._flush_deferred()
        old_T = {k: self.hist_states[k].world_T_body for k in res.states}
        o = kfs[0].kf_id
        span = np.linalg.norm(old_T[kfs[-1].kf_id][:3, 3] - old_T[o][:3, 3])
        new_span = np.linalg.norm(res.states[kfs[-1].kf_id].world_T_body[:3, 3] - res.states[o].world_T_body[:3, 3])
        log.info("tracker=%s: history refinement %d at frame %d over %d keyframes, %d landmarks: end-to-end "
                 "distance x%.3f, start x%.2f (%.0f ms)", self.name, self.refinements, frame.index, len(kfs),
                 len(res.points), new_span / max(span, 1e-9), res.scale, (time.perf_counter() - t0) * 1e3)
        ratio = new_span / max(span, 1e-9)
        if not scale_change_allowed(ratio, cfg, applied_before=bool(self.counts.get("refinements"))):
            self.counts["refinement_rejected"] = self.counts.get("refinement_rejected", 0) + 1
            log.warning("tracker=%s: history refinement not applied (scale x%.2f)", self.name, ratio)
            self._settle()
            return self._flush_deferred()
        self.counts["refinements"] = self.refinements
        self._reseed_window(res, window, kf)
        self.hist_states.update(res.states)
        for k, st in res.states.items():   # keyframes already in the map follow
            if k in self.hist_map:
                self.keyframe_map.update_pose(self.hist_map[k], st.world_T_body @ self.imu_T_cam)
        if not self._defer_map():
            self._settle()
        if cfg.refine_map_start and self.refinements == min(MAP_START_AT, len(cfg.refine_after_s)):
            held = set(self.deferred)
            start = [k.kf_id for k in kfs if k.kf_id not in self.hist_map and k.kf_id not in held
                     and k.t_ns < self.start_t and k.kf_id in self.hist_frames]
            self.deferred = start + self.deferred
        mapped = {} if self._defer_map() else \
            {r.frame_index: r for r in self._flush_deferred(res.states, res.points, res.views)}
        return self._recover_history(kfs, old_T, res.states, frame, mapped)

    def _reseed_window(self, res, window: list[int], newest) -> None:
        import gtsam

        from .backend import State

        by_id = {k.kf_id: k for k in self.history}
        self.backend.reset()
        added: list[int] = []
        cov = {k: v for k, v in res.marginals.items()}
        for i, k in enumerate(window):
            st = res.states[k]
            pim = None
            if i > 0 and not self.imu.has_gap(by_id[window[i - 1]].t_ns, by_id[k].t_ns):
                pim = gtsam.PreintegratedCombinedMeasurements(self.pim_params, res.states[window[i - 1]].bias)
                self.imu.integrate(pim, by_id[window[i - 1]].t_ns, by_id[k].t_ns)
            prior = None
            if i == 0:
                prior = {"pose": np.array([0.01] * 3 + [0.01] * 3), "velocity": 0.05, "bias": (0.05, 0.005),
                         "covariances": cov}
            added.append(k)
            new = {tid: (res.points[tid], {v: uv for v, uv in vs.items() if v in added})
                   for tid, vs in res.views.items()
                   if k in vs and max(v for v in vs if v in window) == k and sum(v in window for v in vs) >= 2}
            self.backend.add_keyframe(k, State(st.world_T_body, st.velocity, st.bias), pim=pim, prior=prior,
                                      new_landmarks=new)
        self.backend.update()
        for _ in range(2):
            self.backend.smoother.update()
        self.backend.estimate = self.backend.smoother.calculateEstimate()
        dropped = self.backend.reject_outliers()
        if dropped:
            self.frontend.drop(dropped)
        live = set(self.backend.window_kfs)
        self.kfs = {k: by_id[k] for k in self.backend.window_kfs if k in by_id}
        current = set(newest.ids.tolist())
        self.track_obs = {}
        for k in self.backend.window_kfs:
            kt = by_id.get(k)
            if kt is None:
                continue
            for tid, uv in zip(kt.ids.tolist(), kt.uv):
                if tid in current and tid not in dropped and not self.backend.has_landmark(tid):
                    self.track_obs.setdefault(tid, {})[k] = uv
        self.map_kfs = {k: m for k, m in self.hist_map.items() if k in live}

    def _recover_history(self, kfs, old_T: dict, new: dict, frame: Frame, mapped: dict) -> list[TrackingResult]:
        """Every posed frame since the history's first keyframe, moved (see the module docstring)."""
        from smapkit.core.geometry import interpolate_corrections
        from smapkit.datasets.poses import interpolate_poses

        times = np.array([k.t_ns for k in kfs], np.int64)
        cam_new = np.stack([new[k.kf_id].world_T_body @ self.imu_T_cam for k in kfs])
        corr = np.stack([new[k.kf_id].world_T_body @ np.linalg.inv(old_T[k.kf_id]) for k in kfs])
        out = []
        oldest = frame.index - int(self.config.recover_max_frames)
        todo = [(i, ts, t, p) for i, ts, t, p in self.posed if times[0] <= t < times[-1] and i > oldest]
        if not todo:
            return list(mapped.values())
        q = np.array([t for _, _, t, _ in todo], np.int64)
        plain = interpolate_poses(q, times, cam_new, max_gap_ns=2 ** 62)
        moved = interpolate_corrections(q, times, corr)
        after = {a.kf_id: b for a, b in zip(kfs[:-1], kfs[1:])}
        t_of = {k.kf_id: k.t_ns for k in kfs}
        for j, (index, ts, t, old_pose) in enumerate(todo):
            if old_pose is None:
                pose = plain[j]
            else:   # the correction acts on world_T_body, hence on world_T_cam
                pose = self._segment_correction(index, t, new, after, t_of, moved[j]) @ np.asarray(old_pose)
            if pose is None or not np.isfinite(pose).all():
                continue
            r = mapped.pop(index, None)
            out.append(TrackingResult(index, ts, np.array(pose, np.float64), ok=True,
                                      keyframe=r.keyframe if r is not None else None))
        out.extend(mapped.values())
        out.sort(key=lambda r: r.frame_index)
        # what is posed now is the refined pose (a later refinement corrects from it)
        fixed = {r.frame_index: r.world_T_cam for r in out}
        self.posed = deque(((i, ts, t, fixed.get(i, p)) for i, ts, t, p in self.posed), maxlen=self.posed.maxlen)
        # the moved frames now sit between their keyframes' refined states
        at = np.searchsorted(times, np.array([t for _, _, t, _ in todo], np.int64), side="right") - 1
        for (index, _, _, _), i in zip(todo, at):
            if index in fixed and i >= 0:
                self.posed_ref[index] = (kfs[i].kf_id, new[kfs[i].kf_id].world_T_body)
        for a, b in zip(kfs[:-1], kfs[1:]):
            self.kf_predicted[b.kf_id] = (a.kf_id, new[b.kf_id].world_T_body)
        visual = getattr(self, "visual_posed", set())     # reported ok by the visual start
        was_not_ok = sum(1 for i, _, _, p in todo if p is None and i in fixed and i not in visual)
        self.visual_posed = visual - fixed.keys()
        self.counts["recovered_frames"] += was_not_ok
        self.counts["frames_not_ok"] -= was_not_ok
        return out

    def _segment_correction(self, index: int, t: int, new: dict, after: dict, t_of: dict,
                            fallback: np.ndarray) -> np.ndarray:
        """The correction of frame ``index`` (at IMU time ``t``) posed from keyframe ``a``'s state
        then: ``new[a] inv(a then)``, blended by time towards the next keyframe ``b``'s
        ``new[b] inv(b as predicted from a)`` (``after``: kf id -> next keyframe, ``t_of``: kf id
        -> IMU time, both of the batch's keyframes); ``fallback`` (the correction interpolated
        between the keyframes' latest states) when the frame was not posed from a keyframe of
        the batch. The latest states moved after the frame was posed (the window smooths): a
        correction from them alone shifts the frames between keyframes by as much."""
        from smapkit.core.geometry import interpolate_corrections

        ref = self.posed_ref.get(index)
        if ref is None or ref[0] not in new:
            return fallback
        a, a_then = ref
        corr_a = new[a].world_T_body @ np.linalg.inv(a_then)
        b = after.get(a)
        pred = self.kf_predicted.get(b.kf_id) if b is not None else None
        if pred is None or pred[0] != a or b.kf_id not in new or t <= t_of[a]:
            return corr_a
        corr_b = new[b.kf_id].world_T_body @ np.linalg.inv(pred[1])
        anchors = np.array([t_of[a], b.t_ns], np.int64)
        return interpolate_corrections(np.array([t], np.int64), anchors, np.stack([corr_a, corr_b]))[0]
