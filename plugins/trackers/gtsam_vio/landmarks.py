"""What :class:`.tracker.GtsamVioTracker` does with landmarks: triangulating new ones from the
window's tracks, posing a visual-only frame on them (PnP), and handing keyframes with their
landmark observations to the :class:`~smapkit.core.interfaces.KeyframeMap` (poses refined there
while they stay in the window). The state lives on the tracker."""
from __future__ import annotations

import numpy as np

from smapkit.core.types import Frame, Keyframe, Observations

from .frontend import KeyframeTracks


class LandmarkMixin:
    """The landmark methods of :class:`.tracker.GtsamVioTracker`."""

    def _triangulate(self, kf: KeyframeTracks, world_T_body: np.ndarray, tracks, is_lm) -> dict:
        """New landmarks among the tracks of keyframe ``kf`` (predicted pose ``world_T_body``)."""
        from .init import triangulate

        cfg = self.config
        K_inv = np.linalg.inv(self.K)
        f = self.K[0, 0]
        cur_c_T_w = np.linalg.inv(world_T_body @ self.imu_T_cam)
        c_T_w = {}
        for k in self.backend.window_kfs:
            if k != kf.kf_id:
                c_T_w[k] = np.linalg.inv(self.backend.state(k).world_T_body @ self.imu_T_cam)
        cos_min = np.cos(np.radians(cfg.min_ray_angle_deg))
        new = {}
        thr = cfg.max_triangulation_px / f
        for tid, uv, m in zip(tracks.ids.tolist(), tracks.uv, is_lm):
            if m:
                continue
            views = self.track_obs.get(tid)
            if not views:
                continue
            ks = [k for k in views if k in c_T_w]
            if not ks:
                continue
            x_cur = K_inv[:2, :2] @ uv + K_inv[:2, 2]
            ray_cur = cur_c_T_w[:3, :3].T @ np.array([x_cur[0], x_cur[1], 1.0])
            ray_cur /= np.linalg.norm(ray_cur)
            best, best_cos = None, 1.0
            for k in ks:
                xk = K_inv[:2, :2] @ views[k] + K_inv[:2, 2]
                ray = c_T_w[k][:3, :3].T @ np.array([xk[0], xk[1], 1.0])
                c = float(ray @ ray_cur) / np.linalg.norm(ray)
                if c < best_cos:
                    best, best_cos = k, c
            if best is None or best_cos > cos_min:
                continue
            Ts = [cur_c_T_w] + [c_T_w[k] for k in ks]
            xs = [x_cur] + [K_inv[:2, :2] @ views[k] + K_inv[:2, 2] for k in ks]
            X = triangulate(Ts, xs)
            if not np.isfinite(X).all():
                continue
            ok = True
            for T, x in zip(Ts, xs):
                p = T[:3, :3] @ X + T[:3, 3]
                if not (cfg.min_depth_m <= p[2] <= cfg.max_depth_m) or np.linalg.norm(p[:2] / p[2] - x) > thr:
                    ok = False
                    break
            if ok:
                vs = {k: views[k] for k in ks}
                vs[kf.kf_id] = uv
                new[tid] = (X, vs)
        return new

    # ------------------------------------------------------------------ visual only
    def _vo_predict(self, tracks) -> np.ndarray:
        """Camera (= body) pose by PnP on the tracked landmarks from a constant-velocity guess."""
        last = self.last_pose @ np.linalg.inv(self.imu_T_cam)
        guess = last if self.prev_pose is None else last @ (np.linalg.inv(self.prev_pose) @ last)
        pts, img = [], []
        for tid, uv in zip(tracks.ids.tolist(), tracks.uv):
            if self.backend.has_landmark(tid):
                pts.append(self.backend.landmark(tid))
                img.append(uv)
        if len(pts) < 8:
            return guess
        from .init import pnp
        c_T_w = pnp(np.asarray(pts), np.asarray(img), self.K, np.linalg.inv(guess), 3.0)
        return guess if c_T_w is None else np.linalg.inv(c_T_w)

    def _vo_remember(self, pose: np.ndarray) -> None:
        self.prev_pose = self.last_pose @ np.linalg.inv(self.imu_T_cam)

    # ------------------------------------------------------------------ map
    def _maybe_map_keyframe(self, frame: Frame, kf: KeyframeTracks, world_T_cam: np.ndarray) -> Keyframe | None:
        from smapkit.core.geometry import pose_distance

        provisional = self._defer_map()   # mapped once the history refinement sets the scale ...
        if provisional and not self.config.refine_early_depth:
            self._defer(frame, kf)
            return None
        d = self.config.map_keyframe_distance
        if self.last_map_pose is not None and d > 0 and \
                pose_distance(np.linalg.inv(self.last_map_pose) @ world_T_cam)[0] < d:
            return None
        lids, uv, depth, reproj = self.backend.observations_of(kf.kf_id)
        keep = np.isfinite(reproj) & (depth > 0)
        obs = Observations(uv[keep].astype(np.float32), depth[keep].astype(np.float32),
                           reproj[keep].astype(np.float32), lids[keep].astype(np.int64))
        map_id = self.next_map_id
        self.next_map_id += 1
        keyframe = Keyframe(map_id, frame.index, frame.timestamp_ns, frame.image, frame.camera,
                            np.array(world_T_cam, np.float64), obs)
        self.keyframe_map.add(keyframe, provisional)   # ... or at once, provisional (refine_early_depth)
        if provisional:
            self.provisional.append(map_id)
        self.map_kfs[kf.kf_id] = map_id
        if hasattr(self, "hist_map"):
            self.hist_map[kf.kf_id] = map_id
        self.last_map_pose = np.array(world_T_cam, np.float64)
        self.counts["map_keyframes"] += 1
        return keyframe

    def _refine_map_poses(self) -> None:
        live = set(self.backend.window_kfs)
        for kf_id in list(self.map_kfs):
            if kf_id not in live:
                del self.map_kfs[kf_id]
                continue
            pose = self.backend.state(kf_id).world_T_body @ self.imu_T_cam
            if np.isfinite(pose).all():
                self.keyframe_map.update_pose(self.map_kfs[kf_id], pose)
