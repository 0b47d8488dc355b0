"""Visual-inertial batch over the whole history of keyframes (ORB-SLAM3's inertial refinement,
done as a full bundle adjustment).

The sliding window sees seconds of motion; on slow motion its scale sits in a flat valley and
reaches metric only seconds after the start. :func:`refine_history` solves, once, every
keyframe since the start together in one GTSAM factor graph:

- ``X(k)``, ``V(k)``, ``B(k)`` per keyframe, initialised at the tracker's latest estimate;
- ``CombinedImuFactor`` between consecutive keyframes, preintegrated again from the IMU
  buffer with the earlier keyframe's bias estimate (a loose bias link across an IMU gap);
- a landmark per track seen by at least ``min_views`` keyframes with ``min_ray_deg`` of ray
  angle, triangulated from the estimate, with a robust projection factor per view (views
  beyond ``outlier_px`` after a first solve are removed and the graph solved again);
- the gauge: a prior on the first keyframe's pose (position tight, rotation loose: gravity
  fixes roll and pitch), weak priors on its velocity and bias.

Levenberg-Marquardt solves it; the scale, gravity direction, biases and velocities of the
history all move (nothing is held but the gauge). Optionally the solve is started from several
scales of the estimate about the first keyframe and the lowest error is kept.

:class:`HistoryResult` returns the new states, the landmarks with their kept views and the
marginal covariances of one keyframe (the prior a sliding window re-seeded there starts from).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .backend import B, L, V, X, State, lm_params

log = logging.getLogger(__name__)


@dataclass
class HistoryResult:
    states: dict[int, State]                        # kf id -> refined state
    points: dict[int, np.ndarray]                   # landmark (track) id -> world point
    views: dict[int, dict[int, np.ndarray]]         # landmark id -> {kf id: uv} kept
    error: float                                    # final graph error
    scale: float                                    # start multiple of the best solve
    marginals: dict[str, np.ndarray] = field(default_factory=dict)   # "pose", "velocity", "bias" of ``marginal_kf``
    errors: dict[float, float] = field(default_factory=dict)         # error per start multiple


def _views(kfs) -> dict[int, dict[int, np.ndarray]]:
    out: dict[int, dict[int, np.ndarray]] = {}
    for k in kfs:
        for tid, uv in zip(k.ids.tolist(), k.uv):
            out.setdefault(int(tid), {})[k.kf_id] = np.asarray(uv, np.float64)
    return out


def triangulate_tracks(kfs, cam_poses: dict[int, np.ndarray], K: np.ndarray, *, min_views: int = 3,
                       min_ray_deg: float = 1.2, max_px: float = 3.0, min_depth: float = 0.1,
                       max_depth: float = 40.0) -> tuple[dict[int, np.ndarray], dict[int, dict[int, np.ndarray]]]:
    """Landmarks of the tracks of ``kfs`` (``KeyframeTracks``) in cameras ``world_T_cam``:
    ``(points, views)``; a view beyond ``max_px`` (or behind the camera) is left out.

    Per track with ``min_views`` views in posed keyframes or more: skipped when every pair of
    its rays is within ``min_ray_deg``; linear (DLT) triangulation from all its views; kept with
    the views whose reprojection is within ``max_px`` at a depth in ``[min_depth, max_depth]``,
    when at least ``max(2, min_views)`` are. Tracks with the same number of views are solved
    together (:func:`.init.triangulate_many`), in the order of the tracks."""
    from .init import triangulate_many

    K_inv = np.linalg.inv(K)
    c_T_w = {k: np.linalg.inv(T) for k, T in cam_poses.items()}
    cos_min = np.cos(np.radians(min_ray_deg))
    tracks = [(tid, views, ks) for tid, views in _views(kfs).items()
              for ks in [[k for k in views if k in c_T_w]] if len(ks) >= min_views]
    by_views: dict[int, list[int]] = {}
    for i, (_, _, ks) in enumerate(tracks):
        by_views.setdefault(len(ks), []).append(i)
    found: dict[int, tuple[np.ndarray, dict[int, np.ndarray]]] = {}
    for members in by_views.values():
        T = np.stack([np.stack([c_T_w[k] for k in tracks[i][2]]) for i in members])          # (m, n, 4, 4)
        uv = np.stack([np.stack([tracks[i][1][k] for k in tracks[i][2]]) for i in members])  # (m, n, 2)
        xs = np.einsum("ij,mnj->mni", K_inv[:2, :2], uv) + K_inv[:2, 2]                        # normalised
        rays = np.einsum("mnji,mnj->mni", T[..., :3, :3],
                         np.concatenate([xs, np.ones(xs.shape[:-1] + (1,))], axis=-1))         # R^T x
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        wide = np.einsum("mai,mbi->mab", rays, rays).min(axis=(1, 2)) <= cos_min
        Xw = triangulate_many(T, xs)                                                          # (m, 3)
        usable = wide & np.isfinite(Xw).all(axis=1)
        p = np.einsum("mnij,mj->mni", T[..., :3, :3], Xw) + T[..., :3, 3]                     # (m, n, 3)
        z = p[..., 2]
        depth_ok = (z >= min_depth) & (z <= max_depth)
        proj = np.einsum("ij,mnj->mni", K[:2, :2], p[..., :2] / np.where(depth_ok, z, 1.0)[..., None]) + K[:2, 2]
        good = depth_ok & (np.linalg.norm(proj - uv, axis=-1) <= max_px)
        for row, i in enumerate(members):
            if not usable[row]:
                continue
            tid, views, ks = tracks[i]
            kept_views = {k: views[k] for k, ok in zip(ks, good[row]) if ok}
            if len(kept_views) >= max(2, min_views):
                found[i] = (Xw[row], kept_views)
    points, kept = {}, {}
    for i in sorted(found):          # the tracks' order: the graphs are built in it
        points[tracks[i][0]], kept[tracks[i][0]] = found[i]
    return points, kept


def _inlier_views(views, points, cam_T_world: dict[int, np.ndarray], K: np.ndarray, max_px: float,
                  min_depth: float) -> dict[int, dict[int, np.ndarray]]:
    """The views of each track within ``max_px`` of its point's projection and in front
    (``min_depth``); tracks left with fewer than two views are dropped."""
    rows = [(tid, k, uv) for tid, vs in views.items() for k, uv in vs.items()]
    if not rows:
        return {}
    T = np.stack([cam_T_world[k] for _, k, _ in rows])                  # (N, 4, 4)
    P = np.stack([np.asarray(points[tid], np.float64) for tid, _, _ in rows])
    uv = np.stack([np.asarray(uv, np.float64) for _, _, uv in rows])
    p = np.einsum("nij,nj->ni", T[:, :3, :3], P) + T[:, :3, 3]
    z = p[:, 2]
    proj = (p[:, :2] / np.where(z > min_depth, z, 1.0)[:, None]) @ K[:2, :2].T + K[:2, 2]
    good = (z > min_depth) & (np.linalg.norm(proj - uv, axis=1) <= max_px)
    kept: dict[int, dict[int, np.ndarray]] = {}
    for (tid, k, uv_i), g in zip(rows, good):
        if g:
            kept.setdefault(tid, {})[k] = uv_i
    return {tid: vs for tid, vs in kept.items() if len(vs) >= 2}


def refine_history(kfs, states: dict[int, State], imu, pim_params, K: np.ndarray, imu_T_cam: np.ndarray,
                   pixel_noise, *, min_views: int = 3, min_ray_deg: float = 1.2, outlier_px: float = 3.0,
                   accel_bias_sigma: float = 0.1, gyro_bias_sigma: float = 0.01, iterations: int = 50,
                   scales=(1.0,), marginal_kf: int | None = None, min_depth: float = 0.1,
                   max_depth: float = 40.0, diagonal_damping: bool = False,
                   tolerance: float = 1e-6) -> HistoryResult | None:
    """The batch of the module docstring over ``kfs`` (``KeyframeTracks``, oldest first) from
    ``states`` (kf id -> ``State`` of the body); None when too few landmarks remain."""
    import gtsam

    ids = [k.kf_id for k in kfs]
    body_P_cam = gtsam.Pose3(np.asarray(imu_T_cam, np.float64))
    cal = gtsam.Cal3_S2(float(K[0, 0]), float(K[1, 1]), 0.0, float(K[0, 2]), float(K[1, 2]))
    t_of = {k.kf_id: k.t_ns for k in kfs}
    origin = states[ids[0]].world_T_body[:3, 3]

    def scaled(s: float) -> dict[int, State]:
        out = {}
        for k in ids:
            st = states[k]
            T = st.world_T_body.copy()
            T[:3, 3] = origin + s * (T[:3, 3] - origin)
            out[k] = State(T, s * np.asarray(st.velocity, np.float64), st.bias)
        return out

    def imu_factors(init: dict[int, State], graph) -> None:
        for a, b in zip(ids[:-1], ids[1:]):
            if imu.has_gap(t_of[a], t_of[b]):
                graph.add(gtsam.BetweenFactorConstantBias(B(a), B(b), gtsam.imuBias.ConstantBias(),
                                                          gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05] * 3 + [0.005] * 3))))
                continue
            pim = gtsam.PreintegratedCombinedMeasurements(pim_params, init[a].bias)
            imu.integrate(pim, t_of[a], t_of[b])
            graph.add(gtsam.CombinedImuFactor(X(a), V(a), X(b), V(b), B(a), B(b), pim))

    def build(init: dict[int, State], points, views):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for k in ids:
            st = init[k]
            values.insert(X(k), gtsam.Pose3(st.world_T_body))
            values.insert(V(k), np.asarray(st.velocity, np.float64))
            values.insert(B(k), st.bias)
        first = init[ids[0]]
        graph.add(gtsam.PriorFactorPose3(X(ids[0]), gtsam.Pose3(first.world_T_body),
                                         gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05] * 3 + [1e-3] * 3))))
        graph.add(gtsam.PriorFactorVector(V(ids[0]), np.asarray(first.velocity, np.float64),
                                          gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
        graph.add(gtsam.PriorFactorConstantBias(B(ids[0]), first.bias, gtsam.noiseModel.Diagonal.Sigmas(
            np.array([accel_bias_sigma] * 3 + [gyro_bias_sigma] * 3, np.float64))))
        imu_factors(init, graph)
        # no prior on the landmarks (the sliding window's weak one, summed over a thousand
        # landmarks, would hold the scale where it starts); each has two views at least
        for tid, P in points.items():
            values.insert(L(tid), np.asarray(P, np.float64))
            for k, uv in views[tid].items():
                graph.add(gtsam.GenericProjectionFactorCal3_S2(uv, pixel_noise, X(k), L(tid), cal, body_P_cam))
        return graph, values

    def solve(graph, values):
        params = lm_params(iterations, diagonal_damping, tolerance)
        out = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        return out, float(graph.error(out))

    def from_values(vals) -> dict[int, State]:
        return {k: State(vals.atPose3(X(k)).matrix(), np.asarray(vals.atVector(V(k))), vals.atConstantBias(B(k)))
                for k in ids}

    def cams(st: dict[int, State]) -> dict[int, np.ndarray]:
        return {k: st[k].world_T_body @ imu_T_cam for k in ids}

    best = None
    tried: dict[float, float] = {}
    for s in scales:
        init = scaled(float(s))
        points, views = triangulate_tracks(kfs, cams(init), K, min_views=min_views, min_ray_deg=min_ray_deg,
                                           max_px=2 * outlier_px, min_depth=min_depth, max_depth=max_depth)
        if len(points) < 20:
            continue
        graph, values = build(init, points, views)
        vals, err = solve(graph, values)
        # drop the views beyond outlier_px, solve again
        st = from_values(vals)
        pts = {tid: np.asarray(vals.atPoint3(L(tid))) for tid in points}
        kept = _inlier_views(views, pts, {k: np.linalg.inv(T) for k, T in cams(st).items()}, K, outlier_px, min_depth)
        pts = {tid: pts[tid] for tid in kept}
        if len(pts) < 20:
            continue
        graph, values = build(st, pts, kept)
        vals, err = solve(graph, values)
        tried[float(s)] = err
        log.debug("history batch: %d keyframes, %d landmarks, start x%.3f: error %.1f", len(ids), len(pts), s, err)
        if best is None or err < best[0]:
            best = (err, float(s), vals, graph, pts, kept)
    if best is None:
        return None
    err, s, vals, graph, pts, kept = best
    result = HistoryResult(from_values(vals), {tid: np.asarray(vals.atPoint3(L(tid))) for tid in pts}, kept,
                           err, s, errors=tried)
    if marginal_kf is not None:
        try:
            m = gtsam.Marginals(graph, vals)
            result.marginals = {"pose": m.marginalCovariance(X(marginal_kf)),
                                "velocity": m.marginalCovariance(V(marginal_kf)),
                                "bias": m.marginalCovariance(B(marginal_kf))}
        except RuntimeError as exc:   # an indeterminate system: the caller's fixed sigmas
            log.debug("history batch: no marginals (%s)", exc)
    return result
