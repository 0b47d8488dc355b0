"""Smooth 6-DoF camera-rig trajectories inside a synthetic room.

A trajectory describes the **body** (IMU) frame; the camera is rigidly attached,
``world_T_cam = world_T_body @ BODY_T_CAM``. World z is up, the camera frame is OpenCV
(x right, y down, z forward).

Construction (all deterministic from a seed):
- Position: a clamped cubic B-spline whose control points are waypoints of a random walk
  through free space (each straight segment checked clear). A cubic B-spline stays inside
  the convex hull of four consecutive control points, so it hugs the checked segments.
  Time is scaled so that the mean speed over the trajectory equals the level's speed.
- Orientation: the camera looks at targets on furniture and walls, chosen every
  ``look_interval`` seconds with the yaw change limited by the level's angular-rate budget;
  yaw and pitch of those look directions are interpolated by cubic splines, plus a small
  random roll and a sum of sinusoids ("shake") that grows with difficulty.
- Everything is a spline or a sinusoid, so velocity, acceleration and angular velocity are
  exact derivatives, not finite differences.
- The camera centre is checked against ``scene.free_space`` every 10 ms over the whole
  domain; a failing draw is redrawn (up to ``max_attempts`` times).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

# body_T_cam, EuRoC's ``T_BS`` of cam0 (values of V1 cam0, rotation re-orthonormalised):
# camera x ~ body y, camera y (down) ~ -body x, camera z ~ body z, so the body x axis points
# up when the camera looks level, as on the EuRoC MAV.
_R_BC = np.array([[0.0148655, -0.9998809, 0.0041403],
                  [0.9995572, 0.0149672, 0.0257155],
                  [-0.0257744, 0.0037562, 0.9996607]])
_U, _, _VT = np.linalg.svd(_R_BC)
BODY_T_CAM = np.eye(4)
BODY_T_CAM[:3, :3] = _U @ _VT
BODY_T_CAM[:3, 3] = [-0.0216401, -0.0646770, 0.0098107]
BODY_T_CAM.setflags(write=False)

# Camera axes of a level camera looking along world +x: columns are cam x, y, z in a
# forward-left-up frame (x forward, y left, z up).
_FLU_R_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class _Level:
    speed_mps: float          # mean speed
    rate_dps: float           # yaw/pitch budget of the look-at targets, deg/s
    look_interval_s: float    # time between look-at targets
    roll_deg: float           # std of the slow roll
    shake_deg: float          # amplitude of each shake sinusoid
    shake_hz: tuple[float, float]
    segment_m: tuple[float, float]


LEVELS = {
    "easy": _Level(0.4, 12.0, 2.5, 2.0, 0.4, (0.3, 0.8), (0.8, 1.6)),
    "medium": _Level(0.8, 28.0, 1.6, 4.0, 1.0, (0.4, 1.2), (1.0, 2.2)),
    "difficult": _Level(1.3, 48.0, 1.0, 7.0, 1.8, (0.6, 1.8), (1.2, 2.8)),
}


@dataclass(frozen=True)
class TrajectoryConfig:
    """How a trajectory is drawn.

    Attributes:
        difficulty: ``easy`` / ``medium`` / ``difficult`` (EuRoC-like: mean speed about
            0.4 / 0.8 / 1.3 m/s, angular rate peaks about 15 / 35 / 70 deg/s).
        duration_s: length of the usable part; the trajectory is defined (and checked) for
            ``tail_s`` seconds more, so IMU samples past the last frame exist.
        clearance_m: margin to walls and objects that the camera centre keeps.
        height_m: camera height range above the floor.
        min_look_distance_m: look-at targets are at least this far from the camera.
        max_attempts: redraws before giving up.
    """

    difficulty: str = "easy"
    duration_s: float = 15.0
    tail_s: float = 1.0
    clearance_m: float = 0.3
    height_m: tuple[float, float] = (0.8, 1.9)
    min_look_distance_m: float = 1.2
    max_attempts: int = 60


class Trajectory:
    """Analytic body trajectory on ``[0, t_end]`` seconds.

    Every method takes a float (returns one value) or an (N,) array (returns stacked values).
    """

    def __init__(self, position: BSpline, yaw: BSpline, pitch: BSpline, roll: BSpline,
                 shake: np.ndarray, duration_s: float, t_end: float,
                 body_T_cam: np.ndarray = BODY_T_CAM) -> None:
        self._p = position
        self._v = position.derivative(1)
        self._a = position.derivative(2)
        self._angles = (yaw, pitch, roll)
        self._rates = tuple(s.derivative(1) for s in self._angles)
        self._shake = shake          # (3, K, 3): axis, sinusoid, (amplitude rad, omega rad/s, phase)
        self.duration_s = float(duration_s)
        self.t_end = float(t_end)
        self.body_T_cam = np.array(body_T_cam, dtype=np.float64)

    # --- internal -------------------------------------------------------------------------
    def _euler(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) times -> angles (3, N) yaw/pitch/roll and their rates (3, N)."""
        ang = np.stack([s(t) for s in self._angles])
        rate = np.stack([s(t) for s in self._rates])
        amp, om, ph = self._shake[..., 0], self._shake[..., 1], self._shake[..., 2]
        arg = om[:, :, None] * t[None, None, :] + ph[:, :, None]           # (3, K, N)
        ang = ang + (amp[:, :, None] * np.sin(arg)).sum(1)
        rate = rate + (amp[:, :, None] * om[:, :, None] * np.cos(arg)).sum(1)
        return ang, rate

    def _rotation_and_rate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) -> world_R_body (N, 3, 3) and body angular velocity (N, 3)."""
        (yaw, pitch, roll), (dyaw, dpitch, droll) = self._euler(t)
        Rz, Ry, Rx = _rot(2, yaw), _rot(1, pitch), _rot(0, roll)
        world_R_flu = Rz @ Ry @ Rx
        # Angular velocity of R = Rz Ry Rx in its own frame.
        ez = np.array([0.0, 0.0, 1.0])
        ey = np.array([0.0, 1.0, 0.0])
        w_flu = (np.einsum("nji,nkj,k->ni", Rx, Ry, ez) * dyaw[:, None]
                 + np.einsum("nji,j->ni", Rx, ey) * dpitch[:, None])
        w_flu[:, 0] += droll
        R_bc = self.body_T_cam[:3, :3]
        world_R_body = world_R_flu @ _FLU_R_CAM @ R_bc.T
        w_body = (w_flu @ _FLU_R_CAM) @ R_bc.T          # R_bc @ FLU_R_CAM^T @ w_flu
        return world_R_body, w_body

    # --- public ---------------------------------------------------------------------------
    def pose(self, t_s):
        """world_T_body: (4, 4) for a float, (N, 4, 4) for an (N,) array."""
        t, scalar = _as_array(t_s)
        R, _ = self._rotation_and_rate(t)
        T = np.zeros((t.size, 4, 4))
        T[:, :3, :3] = R
        T[:, :3, 3] = self._p(t)
        T[:, 3, 3] = 1.0
        return T[0] if scalar else T

    def camera_pose(self, t_s):
        """world_T_cam = world_T_body @ body_T_cam, (4, 4) or (N, 4, 4)."""
        return self.pose(t_s) @ self.body_T_cam

    def position(self, t_s):
        """Body origin in the world, (3,) or (N, 3)."""
        t, scalar = _as_array(t_s)
        p = self._p(t)
        return p[0] if scalar else p

    def velocity_world(self, t_s):
        """d/dt of the body origin, m/s, (3,) or (N, 3)."""
        t, scalar = _as_array(t_s)
        v = self._v(t)
        return v[0] if scalar else v

    def acceleration_world(self, t_s):
        """Second derivative of the body origin, m/s^2 (gravity not included), (3,) or (N, 3)."""
        t, scalar = _as_array(t_s)
        a = self._a(t)
        return a[0] if scalar else a

    def angular_velocity_body(self, t_s):
        """omega with dR/dt = R [omega]x, R = world_R_body, rad/s in the body frame."""
        t, scalar = _as_array(t_s)
        _, w = self._rotation_and_rate(t)
        return w[0] if scalar else w

    def camera_twist_world(self, t_s):
        """Camera velocity ``(v_world m/s, omega_world rad/s)``: (6,) or (N, 6)."""
        t, scalar = _as_array(t_s)
        R, w_body = self._rotation_and_rate(t)
        w_world = np.einsum("nij,nj->ni", R, w_body)
        lever = R @ self.body_T_cam[:3, 3]
        out = np.hstack([self._v(t) + np.cross(w_world, lever), w_world])
        return out[0] if scalar else out

    def stats(self, dt: float = 0.01) -> dict:
        """Mean / max speed (m/s) and mean / 95th-percentile / max angular rate (deg/s)
        over ``[0, duration_s]``."""
        t = np.arange(0.0, self.duration_s + 1e-9, dt)
        speed = np.linalg.norm(self.velocity_world(t), axis=1)
        rate = np.degrees(np.linalg.norm(self.angular_velocity_body(t), axis=1))
        return {"mean_speed_mps": float(speed.mean()), "max_speed_mps": float(speed.max()),
                "mean_rate_dps": float(rate.mean()), "p95_rate_dps": float(np.percentile(rate, 95)),
                "max_rate_dps": float(rate.max())}


def _as_array(t_s) -> tuple[np.ndarray, bool]:
    t = np.asarray(t_s, dtype=np.float64)
    return t.reshape(-1), t.ndim == 0


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """(N,) angles -> (N, 3, 3) rotations about a coordinate axis."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[:, axis, axis] = 1.0
    R[:, i, i] = c
    R[:, j, j] = c
    R[:, i, j] = -s
    R[:, j, i] = s
    return R


def _look_angles(d: np.ndarray) -> tuple[float, float]:
    """Direction (3,) -> (yaw, pitch) of a camera looking along it (pitch > 0 = down)."""
    return float(np.arctan2(d[1], d[0])), float(np.arctan2(-d[2], np.hypot(d[0], d[1])))


def _waypoints(scene, cfg: TrajectoryConfig, level: _Level, rng: np.random.Generator,
               length_m: float) -> np.ndarray | None:
    """Random walk of free-space waypoints with clear straight segments, (M, 3), or None."""
    lo = np.asarray(scene.room_min, float)
    hi = np.asarray(scene.room_max, float)
    zlo = lo[2] + cfg.height_m[0]
    zhi = min(lo[2] + cfg.height_m[1], hi[2] - cfg.clearance_m - 0.2)
    margin = cfg.clearance_m + 0.15
    lo_xy, hi_xy = lo[:2] + margin, hi[:2] - margin
    if zhi <= zlo or np.any(hi_xy <= lo_xy):
        return None
    cand = np.column_stack([rng.uniform(lo_xy[0], hi_xy[0], 256), rng.uniform(lo_xy[1], hi_xy[1], 256),
                            rng.uniform(zlo, zhi, 256)])
    ok = np.flatnonzero(scene.free_space(cand, margin=margin))
    if ok.size == 0:
        return None
    points = [cand[ok[0]]]
    heading = rng.uniform(-np.pi, np.pi)
    total = 0.0
    s = np.linspace(0.0, 1.0, 12)[1:]
    while total < length_m:
        n = 48
        turn = rng.uniform(-1.0, 1.0, n) * np.where(np.arange(n) < 32, np.radians(100), np.pi)
        dist = rng.uniform(*level.segment_m, n)
        hdg = heading + turn
        p0 = points[-1]
        nxt = np.column_stack([p0[0] + dist * np.cos(hdg), p0[1] + dist * np.sin(hdg),
                               np.clip(p0[2] + rng.normal(0.0, 0.25, n), zlo, zhi)])
        inside = np.all((nxt[:, :2] >= lo_xy) & (nxt[:, :2] <= hi_xy), axis=1)
        seg = p0[None, None, :] + s[None, :, None] * (nxt - p0)[:, None, :]      # (n, 11, 3)
        clear = scene.free_space(seg.reshape(-1, 3), margin=margin).reshape(n, -1).all(1)
        good = np.flatnonzero(inside & clear)
        if good.size == 0:
            return None
        k = good[0]                      # candidates are already in random order
        points.append(nxt[k])
        heading = hdg[k]
        total += dist[k]
    return np.asarray(points)


def _position_spline(points: np.ndarray, speed: float, t_end: float) -> BSpline | None:
    """Clamped cubic B-spline with ``points`` as control points, timed for mean ``speed``
    over ``[0, t_end]``; None if the waypoints are too short."""
    n, k = len(points), 3
    # Knots from chord-length parameters of the control points, averaged (even speed).
    c = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    inner = np.array([c[j:j + k].mean() for j in range(1, n - k)])
    u_end = c[-1]
    knots = np.concatenate([np.zeros(k + 1), inner, np.full(k + 1, u_end)])
    spl = BSpline(knots, points, k)
    u = np.linspace(0.0, u_end, 4000)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(spl(u), axis=0), axis=1))])
    need = speed * t_end
    if arc[-1] < need:
        return None
    u_stop = float(np.interp(need, arc, u))
    scale = t_end / u_stop                            # seconds per unit of u
    return BSpline(knots * scale, points, k)


def make_trajectory(scene, config: TrajectoryConfig = TrajectoryConfig(), seed: int = 0) -> Trajectory:
    """Draw a trajectory in ``scene`` (a :class:`smapkit.world.scene.Scene`).

    Raises:
        ValueError: unknown difficulty.
        RuntimeError: no collision-free trajectory after ``config.max_attempts`` draws
            (room too small or too cluttered for the clearance).
    """
    if config.difficulty not in LEVELS:
        raise ValueError(f"difficulty must be one of {sorted(LEVELS)}, got {config.difficulty!r}")
    level = LEVELS[config.difficulty]
    rng = np.random.default_rng(seed)
    t_end = config.duration_s + config.tail_s
    for _ in range(config.max_attempts):
        pts = _waypoints(scene, config, level, rng, level.speed_mps * t_end * 1.5 + 3.0)
        if pts is None or len(pts) < 5:
            continue
        pos = _position_spline(pts, level.speed_mps, t_end)
        if pos is None:
            continue
        traj = _orient(scene, config, level, rng, pos, t_end)
        t = np.arange(0.0, t_end + 1e-9, 0.01)
        cam = traj.camera_pose(t)[:, :3, 3]
        if scene.free_space(cam, margin=config.clearance_m).all():
            return traj
    raise RuntimeError(f"no collision-free {config.difficulty} trajectory after "
                       f"{config.max_attempts} attempts; use a larger room or a smaller clearance")


def _targets(scene, rng: np.random.Generator) -> np.ndarray:
    """Candidate look-at points: object centres and random points on the walls (M, 3)."""
    lo = np.asarray(scene.room_min, float)
    hi = np.asarray(scene.room_max, float)
    objs = [0.5 * (np.asarray(a, float) + np.asarray(b, float)) for a, b in scene.objects_bounds()]
    n = 64
    wall = rng.integers(0, 4, n)
    f = rng.uniform(0.1, 0.9, n)
    x = np.where(wall == 0, lo[0], np.where(wall == 1, hi[0], lo[0] + f * (hi[0] - lo[0])))
    y = np.where(wall == 2, lo[1], np.where(wall == 3, hi[1], lo[1] + f * (hi[1] - lo[1])))
    z = lo[2] + rng.uniform(0.2, 0.7, n) * (hi[2] - lo[2])
    walls = np.column_stack([x, y, z])
    return np.vstack([np.asarray(objs).reshape(-1, 3), walls])


def _pick_rich(scene, rng: np.random.Generator, eye: np.ndarray, targets: np.ndarray, pool: np.ndarray) -> int:
    """A random index of ``pool``, favouring targets whose view shows furniture and wall items
    rather than bare walls (probability ~ (0.05 + object share)^2)."""
    share = scene.object_share(eye, targets[pool])
    w = (0.05 + share) ** 2
    return int(rng.choice(pool, p=w / w.sum()))


def _orient(scene, cfg: TrajectoryConfig, level: _Level, rng: np.random.Generator,
            pos: BSpline, t_end: float) -> Trajectory:
    """Add look-at orientation splines, roll and shake to a position spline."""
    n_knots = max(4, int(np.ceil(t_end / level.look_interval_s)) + 1)
    tk = np.linspace(0.0, t_end, n_knots)
    dt = tk[1] - tk[0]
    budget = np.radians(level.rate_dps) * dt
    targets = _targets(scene, rng)
    n_obj = len(scene.objects_bounds())
    yaws, pitches = [], []
    for i, t in enumerate(tk):
        p = pos(t)
        d = targets - p
        dist = np.linalg.norm(d, axis=1)
        ang = np.array([_look_angles(v) for v in d])
        ok = (dist > cfg.min_look_distance_m) & (ang[:, 1] > np.radians(-25)) & (ang[:, 1] < np.radians(50))
        if i == 0:
            prefer = ok & (np.arange(len(d)) < n_obj)
            pick = _pick_rich(scene, rng, p, targets, np.flatnonzero(prefer if prefer.any() else (ok if ok.any() else dist > 0)))
            yaw, pitch = ang[pick]
        else:
            dyaw = np.angle(np.exp(1j * (ang[:, 0] - yaws[-1])))
            within = ok & (np.abs(dyaw) <= budget)
            prefer = within & (np.arange(len(d)) < n_obj)
            pool = np.flatnonzero(prefer if prefer.any() else within)
            if pool.size:
                pick = _pick_rich(scene, rng, p, targets, pool)
            else:                        # nothing in budget: turn toward the nearest direction
                pick = int(np.argmin(np.where(ok, np.abs(dyaw), np.inf))) if ok.any() else int(np.argmin(np.abs(dyaw)))
            yaw = yaws[-1] + float(np.clip(dyaw[pick], -budget, budget))
            pitch = float(np.clip(ang[pick, 1], pitches[-1] - budget, pitches[-1] + budget))
        yaws.append(float(yaw))
        pitches.append(float(np.clip(pitch, np.radians(-25), np.radians(50))))
    rolls = rng.normal(0.0, np.radians(level.roll_deg), n_knots)
    yaw_s = make_interp_spline(tk, np.asarray(yaws), k=3, bc_type="natural")
    pitch_s = make_interp_spline(tk, np.asarray(pitches), k=3, bc_type="natural")
    roll_s = make_interp_spline(tk, rolls, k=3, bc_type="natural")
    n_sin = 3
    shake = np.stack([np.radians(level.shake_deg) * rng.uniform(0.5, 1.0, (3, n_sin)),
                      2 * np.pi * rng.uniform(*level.shake_hz, (3, n_sin)),
                      rng.uniform(0.0, 2 * np.pi, (3, n_sin))], axis=-1)
    return Trajectory(pos, yaw_s, pitch_s, roll_s, shake, cfg.duration_s, t_end)
