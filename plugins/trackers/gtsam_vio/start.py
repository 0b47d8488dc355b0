"""How the GTSAM trackers start: the initialisation half of :class:`.tracker.GtsamVioTracker`.

A static start (IMU quiet and image still for ``static_window_s``) takes gravity and the gyro
bias from the samples at rest. A moving start collects a window of keyframes by parallax, runs
up-to-scale structure from motion on it, aligns it with the preintegrated IMU (scale,
gravity, velocities, gyro bias; :mod:`.init`) and solves the whole window in batch from
several scales, keeping the best; a window whose error is flat in scale slides on. Both hand
over to tracking through :meth:`StartMixin._start_tracking`.
"""
from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from smapkit.core.types import Frame, TrackingResult

from .forked import ForkedSolves, can_fork
from .frontend import KeyframeTracks
from .poses import make_T, yaw_anchor

log = logging.getLogger("smapkit_plugins.trackers.gtsam_vio.tracker")


def fallback_window_sizes(n: int, fallback: int, minimum: int) -> list[int]:
    """Window lengths structure from motion is tried on, longest first: the whole window of
    ``n`` keyframes, then ``fallback`` of the newest (half of ``n`` when that is not fewer),
    halving while at least ``minimum``: 15, 10, 5 (gtsam_vio) and 10, 5 (gtsam_vo)."""
    sizes = [n]
    size = fallback if fallback < n else n // 2
    while size >= max(3, minimum):
        sizes.append(size)
        size //= 2
    return sizes


class StartMixin:
    """The start methods of :class:`.tracker.GtsamVioTracker` (its state lives there)."""

    def _at_rest(self, t: int) -> bool:
        cfg = self.config
        if not self.inertial:
            return False
        from .init import detect_static
        w = int(cfg.static_window_s * 1e9)
        return (self.still_since is not None and t - self.still_since >= w
                and detect_static(self.imu, t - w, t, cfg.static_gyro_std, cfg.static_accel_std,
                                  min_samples=int(0.8 * cfg.static_window_s * self.imu_rate())))

    def imu_rate(self) -> float:
        return 1.0 / self.imu.dt_nominal

    def _initialise(self, frame: Frame, t: int, prev_t: int | None, tracks) -> TrackingResult:
        cfg = self.config
        if self.inertial and self._at_rest(t):
            return self._static_init(frame, t, tracks)
        # moving start: collect keyframes by parallax
        from .init import rotation_compensated_parallax
        if len(tracks) < 30:
            self.init_kfs = []
            return self._not_ok(frame)
        if not self.init_kfs:
            self.init_kfs.append((KeyframeTracks(self.next_kf, t, tracks.ids.copy(), tracks.uv.copy()), frame))
            self.next_kf += 1
            return self._not_ok(frame)
        last, _ = self.init_kfs[-1]
        ids, ia, ib = np.intersect1d(last.ids, tracks.ids, assume_unique=True, return_indices=True)
        if len(ids) < 20:         # lost the window's tracks: start over
            self.init_kfs = []
            return self._not_ok(frame)
        R = self._cam_rotation(last.t_ns, t)
        par = rotation_compensated_parallax(last.uv[ia], tracks.uv[ib], R, self.K)
        dt = (t - last.t_ns) * 1e-9
        f = self.K[0, 0]
        if (par < f * np.radians(cfg.init_kf_parallax_deg) and dt < cfg.kf_max_interval_s) or dt < cfg.kf_min_interval_s:
            return self._not_ok(frame)
        self.init_kfs.append((KeyframeTracks(self.next_kf, t, tracks.ids.copy(), tracks.uv.copy()), frame))
        self.next_kf += 1
        span = (t - self.init_kfs[0][0].t_ns) * 1e-9
        if len(self.init_kfs) < cfg.init_keyframes or span < cfg.init_min_span_s:
            return self._not_ok(frame)
        result = self._moving_init(frame, tracks)
        if result is None:
            # slide the window
            self.init_kfs = self.init_kfs[max(1, len(self.init_kfs) - cfg.init_keyframes + 1):]
            return self._not_ok(frame)
        return result

    def _static_init(self, frame: Frame, t: int, tracks) -> TrackingResult:
        from .backend import State
        from .imu import bias
        from .init import static_state

        cfg = self.config
        w = int(cfg.static_window_s * 1e9)
        R, bg, g_body = static_state(self.imu, t - w, t, self.gravity)
        self._static_bg = bg
        self.gravity_body_at_init = g_body
        anchor = self.last_pose @ np.linalg.inv(self.imu_T_cam) if self.counts["initialisations"] else None
        world_T_body = np.eye(4)
        world_T_body[:3, :3] = R
        if anchor is not None:             # keep the yaw and position of where we were
            world_T_body = yaw_anchor(world_T_body, anchor)
        state = State(world_T_body, np.zeros(3), bias(bg, np.zeros(3)))
        kf = KeyframeTracks(self.next_kf, t, tracks.ids.copy(), tracks.uv.copy())
        self.next_kf += 1
        t0 = time.perf_counter()
        self.backend.add_keyframe(kf.kf_id, state, prior={"pose": np.array([0.02, 0.02, 0.02, 1e-3, 1e-3, 1e-3]),
                                                          "velocity": 0.01, "bias": (0.2, 0.002)}, at_rest=True)
        self.backend.update()
        self.timing_ms["initialisation"].append((time.perf_counter() - t0) * 1e3)
        self.counts["static_initialisations"] += 1
        self._start_anchors = {}       # one pose: no similarity to fit the visual start with
        log.info("tracker=%s: static initialisation at frame %d (gyro bias %s rad/s)", self.name, frame.index,
                 np.round(bg, 4).tolist())
        return self._start_tracking(frame, t, kf, tracks)

    def _moving_init(self, frame: Frame, tracks) -> TrackingResult | None:
        import gtsam

        from .backend import State
        from .imu import bias
        from .init import (align_visual_inertial, bracketed, gyro_bias_from_rotations, refine_scale,
                           structure_from_motion, world_from_c0)

        cfg = self.config
        f = self.K[0, 0]
        self.counts["init_attempts"] += 1
        everything = [k for k, _ in self.init_kfs]
        # the whole window, or its newest keyframes when too few tracks span it (real footage)
        sfm = None
        sizes = fallback_window_sizes(len(everything), cfg.init_fallback_keyframes, cfg.init_min_keyframes)
        for size in sizes:
            kfs = everything[-size:]
            cam_R = None
            if self.inertial:
                cam_R = [self._cam_rotation(kfs[i].t_ns, kfs[i + 1].t_ns) for i in range(len(kfs) - 1)]
            sfm = structure_from_motion(kfs, self.K, cam_R, min_parallax_px=f * np.radians(cfg.init_ref_parallax_deg),
                                        max_reproj_px=cfg.max_triangulation_px,
                                        diagonal_damping=self.backend.cfg.lm_diagonal_damping)
            if sfm is not None:
                break
        if sfm is None:
            self.counts["init_sfm_failures"] += 1
            log.debug("init: structure from motion failed over the newest %s of %d keyframes", sizes, len(everything))
            return None
        c0_T_c = sfm.c0_T_c
        times = [k.t_ns for k in kfs]
        if self.inertial:
            c0_R_b = np.stack([T[:3, :3] @ self.R_bc.T for T in c0_T_c])
            bg = gyro_bias_from_rotations(self.imu, times, c0_R_b)
            if not np.isfinite(bg).all() or np.linalg.norm(bg) > cfg.max_gyro_bias:
                log.debug("init: implausible gyro bias %s", bg)
                return None
            b0 = bias(bg, np.zeros(3))
            pims = []
            for i in range(len(kfs) - 1):
                pim = gtsam.PreintegratedCombinedMeasurements(self.pim_params, b0)
                self.imu.integrate(pim, times[i], times[i + 1])
                pims.append(pim)
            dts = [(times[i + 1] - times[i]) * 1e-9 for i in range(len(kfs) - 1)]
            g_norm = float(np.linalg.norm(self.gravity))
            al = align_visual_inertial(pims, dts, c0_R_b, c0_T_c[:, :3, 3], self.imu_T_cam[:3, 3], g_norm)
            if al is None or abs(al.gravity_norm_free / g_norm - 1) > cfg.gravity_tolerance:
                log.debug("init: alignment rejected (%s)", None if al is None else
                          f"scale {al.scale:.3f}, |g| {al.gravity_norm_free:.2f}")
                return None
            world_R_c0 = world_from_c0(al.gravity_c0, self.gravity)
            s = al.scale if al.scale > 0 else 1.0
            states = []
            for i, T in enumerate(c0_T_c):
                R_wb = world_R_c0 @ c0_R_b[i]
                p_wb = world_R_c0 @ (s * T[:3, 3]) - R_wb @ self.imu_T_cam[:3, 3]
                states.append(State(make_T(R_wb, p_wb), world_R_c0 @ al.velocities_c0[i], b0))
            points = {tid: world_R_c0 @ (s * X) for tid, X in sfm.points.items()}
        else:
            pims = [None] * (len(kfs) - 1)
            depths = []
            T0inv = np.linalg.inv(c0_T_c[0])
            for X in sfm.points.values():
                depths.append((T0inv[:3, :3] @ X + T0inv[:3, 3])[2])
            s = cfg.vo_scene_depth / max(float(np.median(depths)), 1e-9)
            world_R_c0 = np.eye(3)
            states = [State(make_T(T[:3, :3], s * T[:3, 3]), np.zeros(3), None) for T in c0_T_c]
            points = {tid: s * X for tid, X in sfm.points.items()}
        # anchor a re-initialisation at the last pose (yaw and position; VO: the whole pose)
        if self.counts["initialisations"]:
            anchor = self.last_pose @ np.linalg.inv(self.imu_T_cam)
            A = yaw_anchor(states[-1].world_T_body, anchor, full=not self.inertial) @ np.linalg.inv(states[-1].world_T_body)
            states = [State(A @ st.world_T_body, A[:3, :3] @ st.velocity, st.bias) for st in states]
            points = {tid: A[:3, :3] @ X + A[:3, 3] for tid, X in points.items()}
        # the window: every keyframe, landmark and factor, solved in batch from several
        # scales (the linear scale of a short window can sit in the wrong basin), the best kept
        t0 = time.perf_counter()
        landmark_views: dict[int, dict[int, np.ndarray]] = {}
        for k in kfs:
            for tid, uv in zip(k.ids.tolist(), k.uv):
                if tid in points:
                    landmark_views.setdefault(tid, {})[k.kf_id] = uv

        def build(scale: float) -> None:
            self.backend.reset()
            origin = states[-1].world_T_body[:3, 3]
            scaled = [origin + scale * (st.world_T_body[:3, 3] - origin) for st in states]
            for i, k in enumerate(kfs):
                st = states[i]
                T = st.world_T_body.copy()
                T[:3, 3] = scaled[i]
                a, b = max(i - 1, 0), min(i + 1, len(kfs) - 1)
                vel = (scaled[b] - scaled[a]) / max((times[b] - times[a]) * 1e-9, 1e-3)
                st = State(T, vel, st.bias)
                new = {tid: (origin + scale * (points[tid] - origin), views) for tid, views in landmark_views.items()
                       if max(views) == k.kf_id and len(views) >= 2}
                prior = None
                if i == 0:   # the gauge (VIO: yaw and position; VO: the whole pose)
                    rot = 0.05 if self.inertial else 1e-3
                    prior = {"pose": np.array([rot] * 3 + [1e-3] * 3), "velocity": 2.0,
                             "bias": (cfg.init_accel_bias_sigma, 0.01)}
                motion = None
                if not self.inertial and i > 0:
                    motion = (np.linalg.inv(states[i - 1].world_T_body) @ states[i].world_T_body, 0.2, 1.0)
                self.backend.add_keyframe(k.kf_id, st, pim=pims[i - 1] if i > 0 else None, prior=prior,
                                          new_landmarks=new, motion_prior=motion)

        relative, absolute = [1.0], []
        if self.inertial:   # multiples of the linear scale, and absolute ones (unit = the reference baseline)
            relative = list(cfg.init_scale_hypotheses) if al.scale > 0 else []
            absolute = [h / s for h in cfg.init_absolute_scales]
        tried: dict[float, float] = {}
        solved: dict[float, object] = {}   # solutions of solves that stopped before their cap

        def solve(scale: float) -> tuple[float, object]:
            build(scale)
            error = self.backend.solve_queued(cfg.init_solve_iterations)
            return error, self.backend.queued_values() if self.backend.solve_stopped_early else None

        def window_error(scale: float) -> float:
            if scale not in tried:
                window_errors([scale])
            return tried[scale]

        def window_errors(scales) -> None:
            """Solve the window from each of ``scales`` not tried yet; with ``init_parallel`` every
            other one in a forked copy of this process (:mod:`.forked`), the same solves."""
            todo = [sc for sc in dict.fromkeys(scales) if sc not in tried]
            forked = todo[1::2] if cfg.init_parallel and len(todo) > 1 and can_fork() else []
            pending = ForkedSolves(solve, forked) if forked else None
            done = {sc: solve(sc) for sc in todo if sc not in forked}
            if pending is not None:
                theirs = pending.results()
                if theirs is None:      # the copy failed: solve its share here
                    theirs = [solve(sc) for sc in forked]
                else:
                    self.counts["init_solves_forked"] = self.counts.get("init_solves_forked", 0) + len(theirs)
                done.update(zip(forked, theirs))
            for sc in todo:              # in the order a single process solves them
                tried[sc], values = done[sc]
                if values is not None:
                    solved[sc] = values

        def converged() -> dict[float, float]:   # a solve that failed ends far above the others
            low = min(tried.values())
            return {sc: e for sc, e in tried.items() if e <= cfg.init_failed_solve_ratio * low}

        window_errors(relative)
        if not (cfg.init_absolute_if_unbracketed and tried and bracketed(tried, cfg.init_failed_solve_ratio)):
            window_errors(absolute)
        for _ in range(cfg.init_scale_refinements if self.inertial else 0):   # LM barely moves the scale
            scale = refine_scale(converged(), cfg.init_scale_tolerance)
            if scale is None:
                break
            window_error(scale)
        best = min((e, sc) for sc, e in tried.items())
        rise = np.inf
        if self.inertial:
            window_errors([best[1] / 2, best[1] * 2])
            sides = (tried[best[1] / 2], tried[best[1] * 2])
            ok = converged()
            # a failed solve beside the minimum says nothing about the scale: not yet
            rise = min(sides) - best[0] if best[1] / 2 in ok and best[1] * 2 in ok else -np.inf
        log.debug("init: window error per scale (multiple of the linear scale): %s; rise at x0.5 / x2: %.2f",
                  [(round(sc, 3), round(e, 1)) for sc, e in sorted(tried.items())], rise)
        if rise < cfg.init_scale_min_rise:
            if self.init_rejected_since is None:
                self.init_rejected_since = times[-1]
            waited = (times[-1] - self.init_rejected_since) * 1e-9
            if waited < cfg.init_max_wait_s:
                log.debug("init: the scale is not observable yet (window error flat in scale, or failed solves)")
                self.timing_ms["initialisation"].append((time.perf_counter() - t0) * 1e3)
                self.backend.reset()
                return None
            log.warning("tracker=%s: the scale was not observable for %.0f s of moving start (slow motion); "
                        "initialising at the best window solve anyway", self.name, waited)
        build(best[1])
        if best[1] in solved and cfg.init_solve_iterations <= 100:
            self.backend.set_queued_values(solved[best[1]])   # what solving it again up to 100 iterations gives
        else:
            self.backend.solve_queued(100)
        self.backend.update()
        for _ in range(2):
            self.backend.smoother.update()
        self.backend.estimate = self.backend.smoother.calculateEstimate()
        self.backend.reject_outliers()
        self.timing_ms["initialisation"].append((time.perf_counter() - t0) * 1e3)
        last = kfs[-1]
        state = self.backend.state(last.kf_id)
        if not self._healthy(state):
            self.counts["diverged"] += 1
            log.debug("init: window optimisation diverged")
            self.backend.reset()
            return None
        for k in kfs[:-1]:   # the window's keyframes, and its tracks that are not landmarks (candidates)
            self.kfs[k.kf_id] = k
            for tid, uv in zip(k.ids.tolist(), k.uv):
                if not self.backend.has_landmark(tid):
                    self.track_obs.setdefault(tid, {})[k.kf_id] = uv
        recovered = self._recover_window(kfs) if cfg.recover_start else ()
        self.counts["moving_initialisations"] += 1
        kf = KeyframeTracks(last.kf_id, last.t_ns, tracks.ids.copy(), tracks.uv.copy())
        log.info("tracker=%s: moving initialisation at frame %d over %d keyframes (%d landmarks%s)", self.name,
                 frame.index, len(kfs), len(self.backend.landmarks),
                 f", linear scale {al.scale:.3f}, kept x{best[1]:.2f}, |g| free {al.gravity_norm_free:.2f}"
                 if self.inertial else "")
        frame_of = {k.kf_id: f for k, f in self.init_kfs}
        self._start_window = [(k, frame_of[k.kf_id]) for k in kfs[:-1] if k.kf_id in frame_of]
        live = set(self.backend.window_kfs)
        self._start_anchors = {frame_of[k.kf_id].index: self.backend.state(k.kf_id).world_T_body @ self.imu_T_cam
                               for k in kfs if k.kf_id in live and k.kf_id in frame_of}   # for the visual start
        self.init_kfs = []
        return replace(self._start_tracking(frame, last.t_ns, kf, tracks), recovered=recovered)

    def _recover_window(self, kfs: list[KeyframeTracks]) -> tuple[TrackingResult, ...]:
        """The frames of the solved start window before its last keyframe, posed now (they were
        reported ``ok=False``): its keyframes at their optimised poses, in the map at
        ``map_keyframe_distance`` like any keyframe, and the frames between them interpolated
        (linear position, slerp); oldest first. Frames before the window stay not ok."""
        from smapkit.datasets.poses import interpolate_poses

        frame_of = {k.kf_id: f for k, f in self.init_kfs}
        live = set(self.backend.window_kfs)
        kfs = [k for k in kfs if k.kf_id in live]   # a window longer than the backend's lost its oldest
        times = np.array([k.t_ns for k in kfs], np.int64)
        poses = np.stack([self.backend.state(k.kf_id).world_T_body @ self.imu_T_cam for k in kfs])
        by_index = {frame_of[k.kf_id].index: (k, poses[i]) for i, k in enumerate(kfs[:-1]) if k.kf_id in frame_of}
        todo = [(index, ts, t) for index, ts, t in self.unposed if kfs[0].t_ns <= t < kfs[-1].t_ns]
        between = interpolate_poses(np.array([t for _, _, t in todo], np.int64), times, poses, max_gap_ns=2 ** 62)
        out = []
        for (index, ts, _), pose in zip(todo, between):
            keyframe = None
            if index in by_index:
                k, pose = by_index[index]
                keyframe = self._maybe_map_keyframe(frame_of[k.kf_id], k, pose)
            if pose is not None and np.isfinite(pose).all():
                out.append(TrackingResult(index, ts, np.array(pose, np.float64), ok=True, keyframe=keyframe))
        self.unposed.clear()
        self.counts["recovered_frames"] += len(out)
        self.counts["frames_not_ok"] -= len(out)
        return tuple(out)

    def _start_tracking(self, frame: Frame, t: int, kf: KeyframeTracks, tracks) -> TrackingResult:
        self.initialised = True
        self._history_start(getattr(self, "_start_window", []), t)   # the history refinement's
        self._start_window = []
        self.unposed.clear()
        if self.counts["initialised_at_frame"] < 0:
            self.counts["initialised_at_frame"] = int(frame.index)
        self.counts["initialisations"] += 1
        self.kfs[kf.kf_id] = kf
        self.last_kf = kf
        self.kf_state = self.backend.state(kf.kf_id)
        self._history_add(kf, frame)
        self._new_pim()
        self.counts["keyframes"] += 1
        for tid, uv in zip(tracks.ids.tolist(), tracks.uv):
            if not self.backend.has_landmark(tid):
                self.track_obs.setdefault(tid, {})[kf.kf_id] = uv
        pose = self.kf_state.world_T_body @ self.imu_T_cam
        self.prev_pose = None
        keyframe = self._maybe_map_keyframe(frame, kf, pose)
        return self._ok(frame, pose, keyframe)

    def _warm_restart(self, frame: Frame, t: int) -> TrackingResult | None:
        """After a backend failure: a new window at frame ``frame`` (IMU time ``t``) from the
        last keyframe's state carried there by the IMU, with priors around it, and the old
        window's landmarks this frame tracks at their last estimates (their weak priors and this
        view). None when ``warm_restart`` is off, the tracker is visual-only or not tracking, or
        the carried state is not plausible (the caller re-initialises); also None, counted as a
        re-initialisation, when the restarted window fails too."""
        from .backend import State

        cfg = self.config
        tracks = getattr(self, "frame_tracks", None)
        if not (cfg.warm_restart and self.inertial and self.initialised and self.kf_state is not None
                and tracks is not None):
            return None
        try:
            world_T_body, velocity = self._predict(t)
        except Exception:       # the preintegration itself failed: a full re-initialisation
            return None
        if not (np.isfinite(world_T_body).all() and np.isfinite(velocity).all()) or \
                np.linalg.norm(velocity) > cfg.max_speed_mps:
            return None
        bias = self.kf_state.bias
        carried = {}              # the window's landmarks seen in this frame, at their last estimates
        for tid, uv in zip(tracks.ids.tolist(), tracks.uv):
            if self.backend.has_landmark(tid):
                try:
                    point = self.backend.landmark(tid)
                except RuntimeError:   # queued in the update that failed: not in the estimate
                    continue
                if np.isfinite(point).all():
                    carried[tid] = (point, uv)
        self._reset_estimate()
        kf = KeyframeTracks(self.next_kf, t, tracks.ids.copy(), tracks.uv.copy())
        self.next_kf += 1
        self.backend.add_keyframe(kf.kf_id, State(world_T_body, velocity, bias),
                                  prior={"pose": np.array([0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3]),
                                         "velocity": cfg.warm_restart_velocity_sigma, "bias": (0.1, 0.002)})
        if carried:
            self.backend.add_landmarks({tid: (point, {kf.kf_id: uv}) for tid, (point, uv) in carried.items()})
        try:
            self.backend.update()
        except RuntimeError:     # the restarted window failed too: a full re-initialisation
            self.backend.reset()
            self.counts["reinitialisations"] += 1
            log.warning("tracker=%s: tracking lost (the warm restart failed too); re-initialising", self.name)
            return None
        self.counts["warm_restarts"] += 1
        log.warning("tracker=%s: warm restart at frame %d after a backend failure (the last state carried by the "
                    "IMU; the map's frame and scale kept)", self.name, frame.index)
        self.refinements = len(cfg.refine_after_s)   # the scale is carried over: no deferral, no refinement
        return self._start_tracking(frame, t, kf, tracks)
