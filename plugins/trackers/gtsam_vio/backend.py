"""GTSAM sliding-window backend: keyframe states, IMU factors and explicit landmarks.

Variables: ``X(k)`` the body (IMU) pose ``world_T_body`` of keyframe ``k``, and with an IMU
``V(k)`` its world velocity and ``B(k)`` its IMU bias; ``L(j)`` landmark ``j`` (a world point).

Factors:

- ``CombinedImuFactor`` between consecutive keyframes (preintegrated with the bias estimate
  of the earlier one; it also carries the bias random walk);
- ``GenericProjectionFactorCal3_S2`` per landmark observation, with the camera's
  ``imu_T_cam`` as ``body_P_sensor`` and a robust kernel (Huber or Cauchy) on a pixel sigma;
- a weak prior on each landmark at its triangulated position, so a landmark whose
  observations are all removed as outliers stays determined (its information is negligible
  next to two views);
- priors on the first keyframe's state (the gauge; the yaw and position of a VIO and the
  scale of a VO are unobservable); zero-velocity priors and a zero-motion factor between
  keyframes at rest; a weak constant-motion prior between keyframes in visual-only mode.

The window is solved incrementally with ``IncrementalFixedLagSmoother`` (iSAM2): keyframe
keys carry their keyframe sequence number as "time", landmark keys the number of the newest
keyframe that observed them, so the window holds the last ``window`` keyframes and the
landmarks they see; older variables are marginalised (their information stays as a prior).

After each update the observations whose reprojection error exceeds ``outlier_px`` have
their factors removed; the tracker stops tracking them.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from smapkit.core.errors import SmapkitError

log = logging.getLogger(__name__)


@dataclass
class BackendConfig:
    window: int = 20
    """Keyframes kept in the sliding window (20 against 10: ATE 1.4 / 2.4 cm and scale error
    0.5 / 1.1 % on the medium tuning sequence s1, 1.8 / 2.1 cm on the default, ~20 % more time)."""
    pixel_sigma: float = 1.0
    """Standard deviation of a feature position, pixels."""
    robust: str = "huber"
    """Robust kernel of the projection factors: huber, cauchy or none."""
    robust_k: float = 1.5
    """Kernel width in sigmas."""
    outlier_px: float = 3.0
    """Observations with a larger reprojection error after optimisation are removed."""
    settle_outlier_share: float = 0.1
    settle_iterations: int = 4
    """When more than that share of the observations are beyond ``outlier_px``, up to this
    many more iSAM2 iterations run before any is removed."""
    landmark_prior_sigma: float = 3.0
    """Weak prior on a landmark's triangulated position (m; 0 disables)."""
    held_landmark_sigma: float = 0.3
    """m: prior at its estimate on a landmark whose outlier removal leaves it fewer than two
    views (0: none)."""
    extra_iterations: int = 1
    """Extra iSAM2 iterations after each keyframe update. 0 against 1 (full default runs,
    benchmarks/results/vio_mapping_window.md): the tracker alone spends about 25 % less in its
    sliding window and its mean ATE on the tuning sequences 1e / 1m / 2e / 2m is 2.25 against
    2.36 cm, but mean mesh F 0.746 against 0.754 there (1e 0.690 against 0.747, reproduced in
    two more runs each) and 0.668 against 0.670 on sequences 3e / 3m / 4e / 4m: kept at 1."""
    factorization: str = "cholesky"
    """iSAM2's linear solver: "cholesky" or "qr" (slower, robust to nearly indeterminate
    systems such as landmarks seen with little parallax)."""
    reject_in_next_update: bool = False
    """Remove the outliers' factors (and hold their landmarks) in the next keyframe's iSAM2
    update instead of an update of their own: one update fewer per keyframe (about a fifth of
    the sliding window's time); the estimate the frames until then are tracked against still
    holds the outliers' factors (robust kernel). On against off, full default runs on the tuning
    sequences 1e / 1m / 2e / 2m (benchmarks/results/vio_mapping_rejnext.md): mean mesh F 0.777
    against 0.827, 1e falling 0.800 -> 0.604 (its map scale error 2.2 -> 3.5 %), the other three
    0.4-1.0 points higher; off."""
    lm_diagonal_damping: bool = False
    """Levenberg-Marquardt of the tracker's batch solves (the start's window, the history
    refinement, the start's bundle adjustment) damps with the Hessian's diagonal (Marquardt's
    scaling) instead of the identity: the states mix metres, radians, m/s and biases. On
    against off, the tracker alone on the tuning sequences 1e / 1m / 2e / 2m (15 s, 512x384):
    ATE 3.61 / 2.03 / 1.96 / 1.23 against 3.73 / 2.52 / 1.94 / 1.23 cm, scale error 3.29 / 0.11 /
    0.05 / 0.50 against 2.27 / 0.10 / 0.25 / 0.28 %; but the full default run on 1e maps at
    mesh F 0.624 against 0.747 (recall 0.51 against 0.67, keyframe AbsRel 0.038 against 0.027):
    off."""
    lm_tolerance: float = 1e-6
    """Relative and absolute error tolerance at which Levenberg-Marquardt stops in the
    start's window solves (one per scale hypothesis) and the first window's batch solve."""
    relinearize_threshold: float = 0.05
    """iSAM2 relinearisation threshold."""
    relinearize_skip: int = 1
    """iSAM2 checks which variables to relinearise every this many updates. 10 against 1 (the
    five tuning sequences, tracker alone): about 5 % less CPU, mean ATE 2.27 against 2.20 cm,
    |scale error| 0.91 against 0.58 %: kept at 1."""
    zero_velocity_sigma: float = 0.005
    """m/s, prior on the velocity of a keyframe at rest."""
    zero_motion_rot_sigma: float = 0.002
    zero_motion_trans_sigma: float = 0.002
    """rad, m: the identity between-factor of two keyframes at rest."""


def lm_params(iterations: int, diagonal_damping: bool = False, tolerance: float | None = 1e-6):
    """``gtsam.LevenbergMarquardtParams`` of the tracker's batch solves: at most ``iterations``,
    relative and absolute error tolerances ``tolerance`` (None: GTSAM's default 1e-5)."""
    import gtsam

    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(iterations))
    if tolerance is not None:
        params.setRelativeErrorTol(tolerance)
        params.setAbsoluteErrorTol(tolerance)
    params.setDiagonalDamping(bool(diagonal_damping))
    return params


def X(k: int) -> int:
    import gtsam
    return gtsam.symbol("x", int(k))


def V(k: int) -> int:
    import gtsam
    return gtsam.symbol("v", int(k))


def B(k: int) -> int:
    import gtsam
    return gtsam.symbol("b", int(k))


def L(j: int) -> int:
    import gtsam
    return gtsam.symbol("l", int(j))


def _noise(cov, sigmas):
    """A Gaussian noise model of covariance ``cov`` (None: diagonal ``sigmas``)."""
    import gtsam

    if cov is None:
        return gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, np.float64))
    return gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, np.float64))


@dataclass
class State:
    """A keyframe's estimate: ``world_T_body`` 4x4, ``velocity`` (3,), ``bias`` gtsam bias."""

    world_T_body: np.ndarray
    velocity: np.ndarray
    bias: object


class Backend:
    """Sliding-window smoother (see the module docstring).

    Args:
        camera: undistorted pinhole intrinsics.
        imu_T_cam: 4x4 camera pose in the body (IMU) frame.
        inertial: IMU factors and velocity/bias states (False: visual-only).
    """

    def __init__(self, config: BackendConfig, camera, imu_T_cam: np.ndarray, inertial: bool = True) -> None:
        import gtsam

        if config.factorization not in ("cholesky", "qr"):
            raise SmapkitError(f"tracker.backend.factorization={config.factorization!r}; choose cholesky or qr")
        self.cfg = config
        self.inertial = inertial
        self.K = gtsam.Cal3_S2(camera.fx, camera.fy, 0.0, camera.cx, camera.cy)
        self.camera = camera
        self.imu_T_cam = np.asarray(imu_T_cam, np.float64)
        self.body_P_cam = gtsam.Pose3(self.imu_T_cam)
        base = gtsam.noiseModel.Isotropic.Sigma(2, config.pixel_sigma)
        if config.robust == "huber":
            self.pixel_noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(config.robust_k), base)
        elif config.robust == "cauchy":
            self.pixel_noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(config.robust_k), base)
        else:
            self.pixel_noise = base
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        import gtsam

        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        params.relinearizeSkip = int(self.cfg.relinearize_skip)
        params.setFactorization(self.cfg.factorization.upper())
        params.findUnusedFactorSlots = True   # reuse the slots of removed and marginalised factors: bounded memory
        self.smoother = gtsam.IncrementalFixedLagSmoother(float(max(1, self.cfg.window - 1)), params)
        self.seq = -1                     # sequence number of the newest keyframe
        self.window_kfs: list[int] = []   # keyframe ids in the window, oldest first
        self.landmarks: dict[int, dict] = {}   # id -> {"kfs": {kf: factor index}, "last": seq}
        self.obs: list[tuple[int, int, np.ndarray]] = []  # pending (kf, lid, uv) of the current update
        self.estimate = gtsam.Values()
        self.last_kf: int | None = None
        for queued in ("_graph", "_values", "_stamps", "_new_obs"):
            self.__dict__.pop(queued, None)
        self._pending_remove: list[int] = []            # reject_in_next_update: factor slots to remove ...
        self._pending_hold = gtsam.NonlinearFactorGraph()   # ... and the priors holding their landmarks

    @property
    def initialised(self) -> bool:
        return self.last_kf is not None

    def state(self, kf: int) -> State:
        import gtsam

        pose = self.estimate.atPose3(X(kf)).matrix()
        if self.inertial:
            return State(pose, np.asarray(self.estimate.atVector(V(kf))), self.estimate.atConstantBias(B(kf)))
        return State(pose, np.zeros(3), gtsam.imuBias.ConstantBias())

    def has_landmark(self, lid: int) -> bool:
        return lid in self.landmarks

    def landmark(self, lid: int) -> np.ndarray:
        return np.asarray(self.estimate.atPoint3(L(lid)))

    def landmark_ids(self) -> list[int]:
        return list(self.landmarks)

    # ------------------------------------------------------------------ building
    def add_keyframe(self, kf: int, guess: State, *, pim=None, prior: dict | None = None,
                     observations: dict[int, np.ndarray] | None = None,
                     new_landmarks: dict[int, tuple[np.ndarray, dict[int, np.ndarray]]] | None = None,
                     at_rest: bool = False, motion_prior: tuple[np.ndarray, float, float] | None = None) -> None:
        """Queue keyframe ``kf`` with its factors; :meth:`update` solves.

        Args:
            guess: initial estimate of the keyframe's state.
            pim: ``PreintegratedCombinedMeasurements`` from the previous keyframe (inertial).
            prior: ``{"pose": (rot_sigma, trans_sigma) or 6-vector, "velocity": s, "bias": (acc, gyro)}``
                priors around ``guess`` (the first keyframe of a window, or a reset); with
                ``"covariances": {"pose": 6x6, "velocity": 3x3, "bias": 6x6}`` those given are
                used instead (a window re-seeded from the history batch's marginals).
            observations: ``{landmark id: uv}`` of existing landmarks seen by ``kf``.
            new_landmarks: ``{landmark id: (world point, {kf: uv, ...})}`` to create, with
                their observations in ``kf`` and earlier window keyframes.
            at_rest: the rig did not move since the previous keyframe.
            motion_prior: ``(prev_T_cur 4x4, rot_sigma, trans_sigma)`` weak relative-pose prior
                from the previous keyframe (visual-only continuity).
        """
        import gtsam

        if not hasattr(self, "_graph"):
            self._graph, self._values, self._stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
            self._new_obs: list[tuple[int, int]] = []
        g, vals, stamps = self._graph, self._values, self._stamps
        self.seq += 1
        prev = self.last_kf
        vals.insert(X(kf), gtsam.Pose3(guess.world_T_body))
        stamps[X(kf)] = float(self.seq)
        if self.inertial:
            vals.insert(V(kf), np.asarray(guess.velocity, np.float64))
            vals.insert(B(kf), guess.bias)
            stamps[V(kf)] = float(self.seq)
            stamps[B(kf)] = float(self.seq)
        if prior:
            cov = prior.get("covariances") or {}    # full marginals (a re-seeded window) win
            pose_sigma = np.asarray(prior.get("pose", (0.01, 0.01)), np.float64)
            if pose_sigma.size == 2:
                pose_sigma = np.repeat(pose_sigma, 3)
            g.add(gtsam.PriorFactorPose3(X(kf), gtsam.Pose3(guess.world_T_body), _noise(cov.get("pose"), pose_sigma)))
            if self.inertial:
                g.add(gtsam.PriorFactorVector(V(kf), np.asarray(guess.velocity, np.float64), _noise(
                    cov.get("velocity"), np.full(3, float(prior.get("velocity", 0.1))))))
                acc_s, gyro_s = prior.get("bias", (0.1, 0.01))
                g.add(gtsam.PriorFactorConstantBias(B(kf), guess.bias, _noise(
                    cov.get("bias"), np.array([acc_s] * 3 + [gyro_s] * 3, np.float64))))
        if prev is not None and self.inertial and pim is not None:
            g.add(gtsam.CombinedImuFactor(X(prev), V(prev), X(kf), V(kf), B(prev), B(kf), pim))
        elif prev is not None and self.inertial:
            # no IMU between these keyframes (a gap): keep the chain with a loose bias link
            g.add(gtsam.BetweenFactorConstantBias(B(prev), B(kf), gtsam.imuBias.ConstantBias(),
                                                  gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05] * 3 + [0.005] * 3))))
        if prev is not None and at_rest:
            r, t = self.cfg.zero_motion_rot_sigma, self.cfg.zero_motion_trans_sigma
            g.add(gtsam.BetweenFactorPose3(X(prev), X(kf), gtsam.Pose3(),
                                           gtsam.noiseModel.Diagonal.Sigmas(np.array([r] * 3 + [t] * 3))))
        if at_rest and self.inertial:
            g.add(gtsam.PriorFactorVector(V(kf), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, self.cfg.zero_velocity_sigma)))
        if prev is not None and motion_prior is not None:
            rel, rs, ts = motion_prior
            g.add(gtsam.BetweenFactorPose3(X(prev), X(kf), gtsam.Pose3(rel),
                                           gtsam.noiseModel.Diagonal.Sigmas(np.array([rs] * 3 + [ts] * 3))))
        for lid, uv in (observations or {}).items():
            lm = self.landmarks.get(lid)
            if lm is None or kf in lm["kfs"]:
                continue
            self._add_projection(kf, lid, uv)
            lm["last"] = self.seq
            stamps[L(lid)] = float(self.seq)
        self.window_kfs.append(kf)
        self.last_kf = kf
        self.add_landmarks(new_landmarks or {})

    def add_landmarks(self, new_landmarks: dict[int, tuple[np.ndarray, dict[int, np.ndarray]]]) -> None:
        """Queue landmarks ``{id: (world point, {kf: uv})}`` with their window observations."""
        import gtsam

        if not hasattr(self, "_graph"):
            self._graph, self._values, self._stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
            self._new_obs = []
        g, vals, stamps = self._graph, self._values, self._stamps
        for lid, (point, views) in new_landmarks.items():
            if lid in self.landmarks:
                continue
            self.landmarks[lid] = {"kfs": {}, "last": self.seq}
            vals.insert(L(lid), np.asarray(point, np.float64))
            stamps[L(lid)] = float(self.seq)
            if self.cfg.landmark_prior_sigma > 0:
                g.add(gtsam.PriorFactorPoint3(L(lid), np.asarray(point, np.float64),
                                              gtsam.noiseModel.Isotropic.Sigma(3, self.cfg.landmark_prior_sigma)))
            for view_kf, uv in views.items():
                if view_kf in self.window_kfs:
                    self._add_projection(view_kf, lid, uv)

    def _add_projection(self, kf: int, lid: int, uv: np.ndarray) -> None:
        import gtsam

        f = gtsam.GenericProjectionFactorCal3_S2(np.asarray(uv, np.float64).reshape(2), self.pixel_noise, X(kf),
                                                 L(lid), self.K, self.body_P_cam)
        self._new_obs.append((kf, lid, int(self._graph.size())))
        self._graph.add(f)
        self.landmarks[lid]["kfs"][kf] = None   # factor index set after the update
        self.obs.append((kf, lid, np.asarray(uv, np.float64).reshape(2)))

    # ------------------------------------------------------------------ solving
    def solve_queued(self, iterations: int = 100) -> float:
        """Levenberg-Marquardt on the queued graph alone (the initialisation window); its
        values become the initial estimate of the next :meth:`update`. Returns the final error;
        ``solve_stopped_early`` says whether it stopped before ``iterations`` (converged, or
        failed to decrease: a longer cap would have stopped at the same values)."""
        import gtsam

        params = lm_params(iterations, self.cfg.lm_diagonal_damping, self.cfg.lm_tolerance)
        optimizer = gtsam.LevenbergMarquardtOptimizer(self._graph, self._values, params)
        self._values = optimizer.optimize()
        self.solve_stopped_early = optimizer.iterations() < iterations
        return float(self._graph.error(self._values))

    def queued_values(self):
        """A copy of the queued graph's values (after :meth:`solve_queued`: its solution)."""
        import gtsam
        return gtsam.Values(self._values)

    def set_queued_values(self, values) -> None:
        """Replace the queued graph's values, e.g. with an earlier :meth:`queued_values` of the
        same graph."""
        self._values = values

    def update(self, remove: list[int] = (), batch_iterations: int = 0) -> None:
        """Solve with the queued keyframes (raises what GTSAM raises; the caller resets).

        ``batch_iterations``: first solve the queued graph alone with Levenberg-Marquardt
        (the initialisation window, whose linear estimate can be far off in scale).
        """
        import gtsam

        g, vals, stamps = self._graph, self._values, self._stamps
        del self._graph, self._values, self._stamps
        if batch_iterations > 0:
            params = lm_params(batch_iterations, self.cfg.lm_diagonal_damping, self.cfg.lm_tolerance)
            vals = gtsam.LevenbergMarquardtOptimizer(g, vals, params).optimize()
        new_obs, self._new_obs = self._new_obs, []
        remove = [*remove, *self._pending_remove]
        if self._pending_hold.size():
            g.push_back(self._pending_hold)   # after the queued factors: their local indices hold
        self._pending_remove, self._pending_hold = [], gtsam.NonlinearFactorGraph()
        self.smoother.update(g, vals, stamps, remove)
        result = self.smoother.getISAM2Result()
        indices = list(result.getNewFactorsIndices())
        for kf, lid, local in new_obs:
            lm = self.landmarks.get(lid)
            if lm is not None:
                lm["kfs"][kf] = int(indices[local])
        for _ in range(self.cfg.extra_iterations):
            self.smoother.update()
        self.estimate = self.smoother.calculateEstimate()
        self._prune()

    def _prune(self) -> None:
        """Forget marginalised keyframes and landmarks (no longer in the estimate). A
        landmark's views and ``obs`` only ever name window keyframes, so only the keyframes
        that left the window (and the landmarks that left the estimate) are looked for."""
        est = self.estimate
        kept = [k for k in self.window_kfs if est.exists(X(k))]
        gone = set(self.window_kfs).difference(kept)
        self.window_kfs = kept
        lost = {lid for lid in self.landmarks if not est.exists(L(lid))}
        for lid in lost:
            del self.landmarks[lid]
        if gone:
            for lm in self.landmarks.values():
                for k in gone.intersection(lm["kfs"]):
                    del lm["kfs"][k]
        if gone or lost:
            self.obs = [o for o in self.obs if o[0] not in gone and o[1] not in lost]

    def residuals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Active observations after the last update: ``kf (N,), lid (N,), reproj px (N,), depth m (N,)``."""
        if not self.obs:
            z = np.zeros(0)
            return z.astype(np.int64), z.astype(np.int64), z, z
        est = self.estimate
        n = len(self.obs)
        kfs = np.fromiter((o[0] for o in self.obs), np.int64, n)
        lids = np.fromiter((o[1] for o in self.obs), np.int64, n)
        uv = np.array([o[2] for o in self.obs])
        kf_ids, kf_of = np.unique(kfs, return_inverse=True)
        lm_ids, lm_of = np.unique(lids, return_inverse=True)
        cam_T_world = np.stack([np.linalg.inv(est.atPose3(X(k)).matrix() @ self.imu_T_cam) for k in kf_ids])
        points = np.stack([np.asarray(est.atPoint3(L(l))) for l in lm_ids])
        T, P = cam_T_world[kf_of], points[lm_of]
        pc = np.einsum("nij,nj->ni", T[:, :3, :3], P) + T[:, :3, 3]
        z = pc[:, 2]
        zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
        proj = np.column_stack([self.camera.fx * pc[:, 0] / zs + self.camera.cx,
                                self.camera.fy * pc[:, 1] / zs + self.camera.cy])
        err = np.linalg.norm(proj - uv, axis=1)
        err[z <= 0] = np.inf
        return kfs, lids, err, z

    def reject_outliers(self) -> set[int]:
        """Remove factors of observations beyond ``outlier_px`` (one more iSAM2 update);
        returns the landmark ids that lost an observation (the tracker drops them)."""
        kfs, lids, err, _ = self.residuals()
        bad = np.flatnonzero(err > self.cfg.outlier_px)
        for _ in range(self.cfg.settle_iterations):
            if bad.size <= self.cfg.settle_outlier_share * max(1, err.size):
                break
            # many "outliers" at once: the window has not converged yet (a first keyframe
            # after initialisation); iterate before removing inliers with them
            self.smoother.update()
            self.estimate = self.smoother.calculateEstimate()
            kfs, lids, err, _ = self.residuals()
            bad = np.flatnonzero(err > self.cfg.outlier_px)
        if bad.size == 0:
            return set()
        remove, dropped = [], set()
        for i in bad:
            kf, lid = int(kfs[i]), int(lids[i])
            idx = self.landmarks[lid]["kfs"].pop(kf, None)
            if idx is not None:
                remove.append(idx)
            dropped.add(lid)
        bad_set = {(int(kfs[i]), int(lids[i])) for i in bad}
        self.obs = [o for o in self.obs if (o[0], o[1]) not in bad_set]
        import gtsam
        # a landmark left with fewer than two views is held where it is (its weak prior
        # alone leaves iSAM2's system too poorly conditioned: an indeterminate-system error)
        hold = gtsam.NonlinearFactorGraph()
        noise = gtsam.noiseModel.Isotropic.Sigma(3, self.cfg.held_landmark_sigma)
        for lid in dropped if self.cfg.held_landmark_sigma > 0 else ():
            if len(self.landmarks[lid]["kfs"]) < 2:
                hold.add(gtsam.PriorFactorPoint3(L(lid), self.estimate.atPoint3(L(lid)), noise))
        if self.cfg.reject_in_next_update:
            self._pending_remove.extend(remove)
            self._pending_hold.push_back(hold)
            return dropped
        self.smoother.update(hold, gtsam.Values(), {}, remove)
        self.estimate = self.smoother.calculateEstimate()
        self._prune()
        return dropped

    def observations_of(self, kf: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(lids, uv, depth, reproj)`` of keyframe ``kf``'s active observations."""
        kfs, lids, err, z = self.residuals()
        sel = np.flatnonzero(kfs == kf)
        uv = np.array([self.obs[i][2] for i in sel]).reshape(-1, 2)
        return lids[sel], uv, z[sel], err[sel]
