"""``tracker=gtsam_vio`` (visual-inertial) and ``tracker=gtsam_vo`` (monocular, up to scale).

One tracker class, two modes; the parts live beside this module: :mod:`.config` (settings),
:mod:`.frontend` (KLT tracks), :mod:`.imu` (sample buffer, preintegration set-up),
:mod:`.start` (how tracking starts) on :mod:`.init` (static and moving initialisation maths),
:mod:`.landmarks` (new landmarks, the visual-only pose, keyframes into the map),
:mod:`.backend` (GTSAM sliding window), :mod:`.history` and :mod:`.refine` (the visual-inertial
batch over every keyframe since the start at ``refine_after_s``, the window re-seeded from
it, the history re-posed in ``TrackingResult.recovered`` and mapped then).

Per frame:

1. IMU samples are validated into the buffer (NaN, out-of-range and out-of-order samples
   dropped, gaps detected; all counted).
2. The frontend tracks features, its KLT search started where the gyro's rotation puts them.
3. Before initialisation the frame feeds the initialiser and is reported ``ok=False`` with
   the last pose (identity before any). A static start (IMU quiet, image still) initialises
   at once; a moving one once a window of keyframes aligns (:mod:`.init`).
4. Tracking: the pose is the last keyframe's optimised state propagated by the IMU
   (``gtsam_vio``) or a PnP on the window's landmarks from a constant-velocity guess
   (``gtsam_vo``). A keyframe is made on rotation-compensated parallax, a drop of the tracked
   share of the last keyframe's tracks, or time; the tracks seen in two window keyframes with
   enough ray angle are triangulated (depth, reprojection and angle checks) into landmarks,
   the window is solved (:mod:`.backend`), observations that stay outliers are removed and
   their tracks dropped.
5. Keyframes at ``map_keyframe_distance`` (pose distance) from the last map keyframe go to
   the :class:`~smapkit.core.interfaces.KeyframeMap` with the observations of the optimised window
   (landmark id, pixel, depth, post-optimisation reprojection error); their poses are
   refined there with ``update_pose`` while they stay in the window.

Failures (too few tracked landmarks for longer than ``max_visual_loss_s``, speed or biases
beyond their bounds, a GTSAM exception, a timestamp gap, an IMU gap longer than
``max_imu_gap_s``) reset the backend and re-initialise; the new estimate is anchored at the
last pose, and the frames until then are ``ok=False``. After a GTSAM exception while
tracking, ``warm_restart`` instead starts a new window at once from the last keyframe's state
carried to the frame by the IMU (counted in ``warm_restarts``). Nothing raises during tracking except
a missing IMU (``gtsam_vio`` on a dataset without one: use ``gtsam_vo``).

``counts`` holds the state counts (``initialised_at_frame``, ``reinitialisations``,
``frames_not_ok``, bad-input events); ``stats()`` returns them with the time offset and the
backend timing for ``metrics.json``.
"""
from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import replace

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import KeyframeMap, PluginSpec, Tracker
from smapkit.core.types import Frame, SensorRig, TrackingResult

from .config import GtsamVioConfig, GtsamVoConfig
from .frontend import KeyframeTracks
from .poses import calibration_problem, make_T, rigid
from .landmarks import LandmarkMixin
from .refine import RefineMixin
from .start import StartMixin
from .visual_start import VisualStartMixin

log = logging.getLogger(__name__)


class GtsamVioTracker(VisualStartMixin, RefineMixin, StartMixin, LandmarkMixin, Tracker):
    """See the module docstring."""

    trajectory_align = "se3"
    scale_observable = True
    own_process = True   # GTSAM holds the interpreter lock while it solves

    def __init__(self, config: GtsamVioConfig | None = None) -> None:
        self.config = config or GtsamVioConfig()
        self.inertial = bool(self.config.inertial)
        self.name = "gtsam_vio" if self.inertial else "gtsam_vo"
        if not self.inertial:
            self.trajectory_align = "sim3"
            self.scale_observable = False
        recovers = self.config.recover_start or (self.inertial and (bool(self.config.refine_after_s)
                                                                    or self.config.visual_start))
        self.recovers_frames = int(self.config.recover_max_frames) if recovers else 0
        self.counts: dict[str, int] = {}
        self.timing_ms: dict[str, list[float]] = {"backend": [], "frontend": [], "initialisation": []}

    # ================================================================== set-up
    def start(self, rig: SensorRig, keyframe_map: KeyframeMap) -> None:
        super().start(rig, keyframe_map)
        cfg = self.config
        self.counts = {"initialised_at_frame": -1, "initialisations": 0, "reinitialisations": 0,
                       "frames": 0, "frames_not_ok": 0, "keyframes": 0, "map_keyframes": 0,
                       "visual_loss_frames": 0, "backend_failures": 0, "diverged": 0,
                       "timestamp_gaps": 0, "timestamp_backwards": 0, "imu_gaps": 0,
                       "bad_imu_samples": 0, "frames_without_imu": 0, "bad_images": 0,
                       "bad_calibration": 0, "static_initialisations": 0, "moving_initialisations": 0,
                       "init_attempts": 0, "init_sfm_failures": 0, "recovered_frames": 0, "warm_restarts": 0,
                       "visual_start_at_frame": -1, "visual_start_frames": 0, "visual_start_taken_back": 0}
        self.timing_ms = {"backend": [], "frontend": [], "initialisation": []}
        self.disabled = False
        self.initialised = False
        self.kf_state = None
        self.still_since: int | None = None
        self.still_tracks: list = []           # (t, ids, uv) of the still frames of the last window
        self.last_pose = np.eye(4)
        self.last_frame_t: int | None = None
        self.unposed: deque = deque(maxlen=max(1, self.recovers_frames))   # (index, ts, IMU t) before a start
        cam = rig.camera
        problem = calibration_problem(rig, self.inertial)
        if reason := self.rig_problem(rig):
            raise SmapkitError(reason)
        if problem:
            self.disabled = True
            self.counts["bad_calibration"] = 1
            log.error("tracker=%s: %s; every frame is reported ok=False with the identity pose", self.name, problem)
            return
        from .backend import Backend
        from .frontend import Frontend
        from .imu import ImuBuffer

        self.K = cam.K
        self.imu_T_cam = np.asarray(rig.imu_T_cam, np.float64) if self.inertial else np.eye(4)
        self.R_bc = self.imu_T_cam[:3, :3]
        self.frontend = Frontend(cfg.frontend, cam.K, cam.width, cam.height)
        rate = rig.imu_noise.rate_hz if rig.imu_noise is not None else 200.0
        self.imu = ImuBuffer(rate, max_gap_s=max(5.0 / rate, 0.03))
        self.gravity = np.asarray(rig.gravity_world, np.float64)
        self.td_ns = int(round(cfg.time_offset_s * 1e9))
        if self.inertial:
            from .imu import preintegration_params
            self.pim_params = preintegration_params(rig.imu_noise, self.gravity, cfg.imu_noise_scale,
                                                    cfg.imu_bias_walk_scale)
        self.backend = Backend(cfg.backend, cam, self.imu_T_cam, inertial=self.inertial)
        self.next_kf = 0
        self.next_map_id = 0
        self.last_map_pose: np.ndarray | None = None
        self.map_kfs: dict[int, int] = {}    # backend kf -> map id, while in the window
        self._reset_estimate()
        self.visual = None                   # poses before the first visual-inertial start
        self.visual_posed: set[int] = set()  # its frames a history refinement will pose again
        self.visual_result = None            # its result of the frame being tracked
        if self.inertial and cfg.visual_start:
            from .visual_start import VisualStart
            self.visual = VisualStart(cfg, rig, self.recovers_frames)

    def rig_problem(self, rig: SensorRig) -> str | None:
        """Why this tracker cannot run on ``rig`` (:class:`~smapkit.core.capabilities.RigCheckingTracker`)."""
        if self.inertial and rig.imu_noise is None:
            return (f"tracker={self.name} (the default tracker) needs an IMU but the dataset has none (no "
                    "imu_noise in its SensorRig); map it with tracker=gtsam_vo (monocular, up to scale), or "
                    "with its ground-truth poses: tracker=groundtruth (or +experiment=oracle)")
        return None

    def _reset_estimate(self) -> None:
        """Back to the uninitialised state (tracks and the pose anchor are kept)."""
        self._history_lost()
        self._history_reset()
        self.initialised = False
        self.kfs: dict[int, KeyframeTracks] = {}          # backend keyframes in the window
        self.track_obs: dict[int, dict[int, np.ndarray]] = {}   # track id -> {kf: uv} (not landmarks)
        self.init_kfs: list = []
        self.init_rejected_since: int | None = None    # IMU time of the first unobservable window
        self.static_since: int | None = None
        self.pim = None
        self.last_kf: KeyframeTracks | None = None
        self.kf_state = None
        self.visual_loss_since: int | None = None
        self.prev_pose: np.ndarray | None = None      # VO constant velocity
        self.backend.reset()
        self.map_kfs = {}

    def stats(self) -> dict:
        """Counts and settings for ``metrics.json`` (the runner copies this)."""
        out = dict(self.counts)
        out["time_offset_s"] = float(self.config.time_offset_s)
        if self.initialised and self.inertial and self.kf_state is not None:
            b = self.kf_state.bias
            out["gyro_bias"] = [round(float(x), 5) for x in np.asarray(b.gyroscope())]
            out["accel_bias"] = [round(float(x), 4) for x in np.asarray(b.accelerometer())]
        return out

    def stage_timing_ms(self) -> dict[str, float]:
        """Mean milliseconds of the tracker's stages: ``frontend`` per frame, ``backend`` per
        keyframe while tracking, ``initialisation`` per start attempt (a moving start solves its
        window many times)."""
        return {k: float(np.mean(v)) for k, v in self.timing_ms.items() if v}

    # ================================================================== per frame
    def track(self, frame: Frame) -> TrackingResult:
        if not hasattr(self, "keyframe_map"):
            raise SmapkitError(f"tracker={self.name}: call start(rig, keyframe_map) before track()")
        self.counts["frames"] += 1
        if self.disabled:
            return self._not_ok(frame)
        t_cam = int(frame.timestamp_ns)
        if self.last_frame_t is not None and t_cam <= self.last_frame_t:
            self.counts["timestamp_backwards"] += 1
            log.warning("tracker=%s: frame %d has a timestamp not after the previous one; skipped",
                        self.name, frame.index)
            return self._not_ok(frame)
        t = t_cam + self.td_ns
        gap_events = self.imu.events.gaps
        bad_before = self.imu.events.bad_samples
        if self.inertial:
            if not frame.imu and self.last_frame_t is not None:
                self.counts["frames_without_imu"] += 1
            self.imu.add(frame.imu)
            self.counts["bad_imu_samples"] += self.imu.events.bad_samples - bad_before
            if self.imu.events.bad_samples > bad_before:
                log.warning("tracker=%s: frame %d: %d bad IMU samples (NaN / out of range) dropped",
                            self.name, frame.index, self.imu.events.bad_samples - bad_before)
            if self.imu.events.gaps > gap_events:
                self.counts["imu_gaps"] += self.imu.events.gaps - gap_events
                log.warning("tracker=%s: frame %d: IMU gap before %.3f s", self.name, frame.index, t * 1e-9)
            if self.counts["frames"] > 30 and len(self.imu) == 0:
                raise SmapkitError(f"tracker={self.name}: no IMU samples in the first 30 frames; the dataset "
                                   "has no IMU stream, use tracker=gtsam_vo")
        image = frame.image
        if image is None or getattr(image, "ndim", 0) not in (2, 3) or image.shape[0] != self.rig.camera.height \
                or image.shape[1] != self.rig.camera.width:
            self.counts["bad_images"] += 1
            return self._not_ok(frame)
        prev_t = self.last_frame_t
        self.last_frame_t = t_cam
        if prev_t is not None and (t_cam - prev_t) * 1e-9 > self.config.max_frame_gap_s:
            self.counts["timestamp_gaps"] += 1
            log.warning("tracker=%s: %.2f s without frames before frame %d; re-initialising",
                        self.name, (t_cam - prev_t) * 1e-9, frame.index)
            self._lose("timestamp gap")
            self.frontend.reset()
            prev_t = None
        try:
            return self._track(frame, t, None if prev_t is None else prev_t + self.td_ns)
        except SmapkitError:
            raise
        except Exception as exc:  # GTSAM / OpenCV numerical failures: reset, keep the run alive
            self.counts["backend_failures"] += 1
            first_line = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
            log.warning("tracker=%s: frame %d: %s: %s", self.name, frame.index, type(exc).__name__, first_line)
            restarted = self._warm_restart(frame, t)
            if restarted is not None:
                return restarted
            self._lose("exception")
            visual, self.visual_result = self.visual_result, None   # a failed start attempt: the visual start's pose
            if visual is not None and visual.frame_index == frame.index:
                return self._with_visual_start(self._not_ok(frame), visual)
            return self._not_ok(frame)

    def finish(self) -> None:
        c = self.counts
        if not c:
            return
        log.info("tracker=%s: %d frames, initialised at frame %d, %d re-initialisations, %d frames not ok, "
                 "%d keyframes (%d in the map)", self.name, c.get("frames", 0), c.get("initialised_at_frame", -1),
                 c.get("reinitialisations", 0), c.get("frames_not_ok", 0), c.get("keyframes", 0),
                 c.get("map_keyframes", 0))
        if c.get("initialisations", 0) == 0 and c.get("frames", 0) and not self.disabled:
            log.warning("tracker=%s: never initialised in %d frames: %d moving-start windows tried, %d without a "
                        "structure from motion (too few tracks span the window: fast motion, blur or little "
                        "texture; a shorter window may start it: tracker.init_keyframes, tracker.init_min_span_s)",
                        self.name, c["frames"], c.get("init_attempts", 0), c.get("init_sfm_failures", 0))
        events = {k: v for k, v in c.items() if v and k in ("timestamp_gaps", "timestamp_backwards", "imu_gaps",
                                                             "bad_imu_samples", "frames_without_imu", "bad_images",
                                                             "bad_calibration", "backend_failures", "diverged")}
        if events:
            log.warning("tracker=%s: events: %s", self.name, ", ".join(f"{k}: {v}" for k, v in events.items()))

    # ------------------------------------------------------------------
    def _not_ok(self, frame: Frame, pose: np.ndarray | None = None) -> TrackingResult:
        self.counts["frames_not_ok"] += 1
        pose = self.last_pose if pose is None else pose
        pose = rigid(pose, self.last_pose)
        self.last_pose = pose
        return TrackingResult(frame.index, frame.timestamp_ns, pose.copy(), ok=False)

    def _ok(self, frame: Frame, pose: np.ndarray, keyframe=None, ok: bool = True) -> TrackingResult:
        pose = rigid(pose, self.last_pose)
        self.last_pose = pose
        if not ok:
            self.counts["frames_not_ok"] += 1
        return TrackingResult(frame.index, frame.timestamp_ns, pose.copy(), ok=ok, keyframe=keyframe)

    def _lose(self, why: str) -> None:
        if self.initialised:
            self.counts["reinitialisations"] += 1
            log.warning("tracker=%s: tracking lost (%s); re-initialising", self.name, why)
        self._reset_estimate()

    def _cam_rotation(self, t0: int, t1: int) -> np.ndarray | None:
        """``c0_R_c1`` of the camera between two IMU times from the gyro (bias removed)."""
        if not self.inertial or not len(self.imu):
            return None
        from .imu import gyro_rotation
        bg = np.asarray(self.kf_state.bias.gyroscope()) if self.kf_state is not None else self._bg_guess()
        Rb = gyro_rotation(self.imu, t0, t1, bg)
        return self.R_bc.T @ Rb @ self.R_bc

    def _bg_guess(self) -> np.ndarray:
        return getattr(self, "_static_bg", np.zeros(3))

    def _track(self, frame: Frame, t: int, prev_t: int | None) -> TrackingResult:
        t0 = time.perf_counter()
        prev_R_cur = self._cam_rotation(prev_t, t) if prev_t is not None else None
        self.frame_tracks = None              # no warm restart from a frame the frontend failed on
        tracks = self.frontend.process(frame.image, prev_R_cur)
        self.frame_tracks = tracks            # for a warm restart after a failure in this frame
        self.timing_ms["frontend"].append((time.perf_counter() - t0) * 1e3)
        self._update_still(tracks, t, prev_t)
        if not self.initialised:
            self.unposed.append((frame.index, frame.timestamp_ns, t))
            visual = self.visual_result = self.visual.track(frame, tracks) if self.visual is not None else None
            res = self._initialise(frame, t, prev_t, tracks)
            self.visual_result = None
            return self._history_posed(self._with_visual_start(res, visual) if visual is not None else res, t,
                                       live=self.initialised)   # a start: posed from its newest keyframe
        return self._history_posed(self._tracking(frame, t, prev_t, tracks), t, live=True)

    def _update_still(self, tracks, t: int, prev_t: int | None) -> None:
        """``still_since``: since when the image has not moved: under ``static_flow_px`` per frame
        and under ``static_drift_px`` over every ``static_window_s``. A camera creeping at under
        ``static_flow_px`` a frame is not at rest (a zero-motion factor there rejects every landmark)."""
        cfg = self.config
        if not (tracks.flow_px < cfg.static_flow_px and prev_t is not None and tracks.tracked > 20):
            self.still_since, self.still_tracks = None, []
            return
        window = int(cfg.static_window_s * 1e9)
        history = self.still_tracks
        while len(history) > 1 and history[1][0] <= t - window:
            history.pop(0)                     # keep one entry at least a window old
        if self.still_since is not None and history:
            _, ref_ids, ref_uv = history[0]
            _, ia, ib = np.intersect1d(ref_ids, tracks.ids, assume_unique=True, return_indices=True)
            if len(ia) <= 20 or np.median(np.linalg.norm(tracks.uv[ib] - ref_uv[ia], axis=1)) >= cfg.static_drift_px:
                self.still_since, history = None, []
        if self.still_since is None:
            self.still_since = prev_t
        history.append((t, tracks.ids.copy(), tracks.uv.copy()))
        self.still_tracks = history

    def _new_pim(self) -> None:
        if self.inertial:
            import gtsam
            self.pim = gtsam.PreintegratedCombinedMeasurements(self.pim_params, self.kf_state.bias)
            self.pim_t = self.last_kf.t_ns

    # ================================================================== tracking
    def _predict(self, t: int):
        """World_T_body and velocity at IMU time ``t`` from the last keyframe's state."""
        import gtsam

        if self.pim_t < t:
            self.imu.integrate(self.pim, self.pim_t, t)
            self.pim_t = t
        nav = gtsam.NavState(gtsam.Rot3(self.kf_state.world_T_body[:3, :3]), self.kf_state.world_T_body[:3, 3],
                             self.kf_state.velocity)
        pred = self.pim.predict(nav, self.kf_state.bias)
        return make_T(pred.attitude().matrix(), np.asarray(pred.position())), np.asarray(pred.velocity())

    def _tracking(self, frame: Frame, t: int, prev_t: int | None, tracks) -> TrackingResult:
        from .backend import State
        from .init import rotation_compensated_parallax

        cfg = self.config
        last = self.last_kf
        if self.inertial:
            if self.imu.has_gap(last.t_ns, t) and self._gap_longer(last.t_ns, t, cfg.max_imu_gap_s):
                log.warning("tracker=%s: IMU gap over %.2f s at frame %d; re-initialising", self.name,
                            cfg.max_imu_gap_s, frame.index)
                self._lose("IMU gap")
                return self._initialise(frame, t, prev_t, tracks)
            world_T_body, vel = self._predict(t)
        else:
            world_T_body, vel = self._vo_predict(tracks), np.zeros(3)
        # landmarks tracked in this frame
        is_lm = np.fromiter((self.backend.has_landmark(i) for i in tracks.ids.tolist()), bool, len(tracks))
        n_lm = int(is_lm.sum())
        at_rest = self.inertial and self._at_rest(t)
        visual_ok = n_lm >= cfg.min_tracked_landmarks or at_rest   # at rest the zero-motion factors hold it
        if not visual_ok:
            self.counts["visual_loss_frames"] += 1
            if self.visual_loss_since is None:
                self.visual_loss_since = t
            elif (t - self.visual_loss_since) * 1e-9 > cfg.max_visual_loss_s:
                self._lose("too few landmarks")
                return self._not_ok(frame, world_T_body @ self.imu_T_cam)
        else:
            self.visual_loss_since = None
        # keyframe decision
        ids, ia, ib = np.intersect1d(last.ids, tracks.ids, assume_unique=True, return_indices=True)
        kf_T_cur = np.linalg.inv(self.kf_state.world_T_body @ self.imu_T_cam) @ (world_T_body @ self.imu_T_cam)
        par = rotation_compensated_parallax(last.uv[ia], tracks.uv[ib], kf_T_cur[:3, :3], self.K) if len(ids) else 0.0
        ratio = len(ids) / max(1, len(last.ids))
        dt = (t - last.t_ns) * 1e-9
        f = self.K[0, 0]
        make_kf = dt >= cfg.kf_min_interval_s and (
            par >= f * np.radians(cfg.kf_parallax_deg) or ratio < cfg.kf_min_tracked_ratio
            or dt >= cfg.kf_max_interval_s)
        if at_rest:
            make_kf = dt >= cfg.kf_max_interval_s
        if not make_kf:
            pose = world_T_body @ self.imu_T_cam
            if not self.inertial:
                self._vo_remember(pose)
            return self._ok(frame, pose, ok=visual_ok)
        # ---- keyframe
        t0 = time.perf_counter()
        kf = KeyframeTracks(self.next_kf, t, tracks.ids.copy(), tracks.uv.copy())
        self.next_kf += 1
        self._history_predicted(kf.kf_id, last.kf_id, world_T_body)
        guess = State(world_T_body, vel, self.kf_state.bias if self.inertial else None)
        obs = {tid: uv for tid, uv, m in zip(tracks.ids.tolist(), tracks.uv, is_lm) if m}
        motion = None
        if not self.inertial:
            motion = (np.linalg.inv(self.kf_state.world_T_body) @ world_T_body, 0.3, 1.0)
        self.backend.add_keyframe(kf.kf_id, guess, pim=self.pim if self.inertial else None, observations=obs,
                                  at_rest=at_rest, motion_prior=motion)
        solve_first = cfg.triangulate_after_solve
        if solve_first:
            self.backend.update()
        new = {}
        if not at_rest:   # new landmarks at the solved pose (or the IMU prediction), then solve
            pose = self.backend.state(kf.kf_id).world_T_body if solve_first else world_T_body
            new = self._triangulate(kf, pose, tracks, is_lm)
            if new:
                self.backend.add_landmarks(new)
        if new or not solve_first:
            self.backend.update()
        dropped = self.backend.reject_outliers()
        if dropped:
            self.frontend.drop(dropped)
        self.timing_ms["backend"].append((time.perf_counter() - t0) * 1e3)
        state = self.backend.state(kf.kf_id)
        if not self._healthy(state):
            self.counts["diverged"] += 1
            self._lose("diverged")
            return self._not_ok(frame, world_T_body @ self.imu_T_cam)
        # bookkeeping of the window
        self.kfs[kf.kf_id] = kf
        live = set(self.backend.window_kfs)
        for k in [k for k in self.kfs if k not in live]:
            del self.kfs[k]
        for tid in list(self.track_obs):
            views = self.track_obs[tid]
            for k in [k for k in views if k not in live]:
                del views[k]
            if not views or self.backend.has_landmark(tid):
                del self.track_obs[tid]
        current = set(tracks.ids.tolist())
        for tid, uv in zip(tracks.ids.tolist(), tracks.uv):
            if not self.backend.has_landmark(tid) and tid not in dropped:
                self.track_obs.setdefault(tid, {})[kf.kf_id] = uv
        for tid in [tid for tid in self.track_obs if tid not in current]:
            del self.track_obs[tid]          # lost tracks never become landmarks
        self.last_kf = kf
        self._history_add(kf, frame)
        recovered = ()
        if self._refine_due(t):   # the history batch; the window is re-seeded from it
            recovered = tuple(self._refine(frame, kf))
            state = self.backend.state(kf.kf_id)
        self.kf_state = state
        self._new_pim()
        self.counts["keyframes"] += 1
        pose = state.world_T_body @ self.imu_T_cam
        self._refine_map_poses()
        # a keyframe posed without enough landmarks (IMU or motion prior alone) stays out of the map
        keyframe = self._maybe_map_keyframe(frame, kf, pose) if visual_ok else None
        if not self.inertial:
            self._vo_remember(pose)
        result = self._ok(frame, pose, keyframe, ok=visual_ok)
        return replace(result, recovered=recovered) if recovered else result

    def _gap_longer(self, t0: int, t1: int, limit_s: float) -> bool:
        spans = [(a, b) for a, b in self.imu.gap_spans if a < t1 and b > t0]
        longest = max([(b - a) * 1e-9 for a, b in spans], default=0.0)
        if self.imu.last_ns is None:
            return True
        longest = max(longest, (t1 - self.imu.last_ns) * 1e-9)
        return longest > limit_s

    def _healthy(self, state) -> bool:
        cfg = self.config
        T = state.world_T_body
        if not np.isfinite(T).all():
            return False
        if not self.inertial:
            return True
        if not np.isfinite(state.velocity).all() or np.linalg.norm(state.velocity) > cfg.max_speed_mps:
            return False
        bg = np.asarray(state.bias.gyroscope())
        ba = np.asarray(state.bias.accelerometer())
        return bool(np.linalg.norm(bg) <= cfg.max_gyro_bias and np.linalg.norm(ba) <= cfg.max_accel_bias)


VIO_SPEC = PluginSpec(name="gtsam_vio", config=GtsamVioConfig,
                      description="GTSAM visual-inertial odometry (KLT, IMU preintegration, sliding window)",
                      target=GtsamVioTracker)
VO_SPEC = PluginSpec(name="gtsam_vo", config=GtsamVoConfig,
                     description="GTSAM monocular visual odometry, up to scale (Sim3 scoring)",
                     target=GtsamVioTracker)
