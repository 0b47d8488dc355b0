"""tracker=groundtruth on a ray-cast, textured box room, and its noise model in isolation.

The room (4 x 3 x 5 m) is ray-cast with Open3D; each hit is coloured by a random value per
7 cm cell of its world position (slightly blurred), so FAST finds corners that stay put on the walls when the
camera moves (what landmark association needs).
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import invert_pose, make_pose, pinhole_rays, so3_exp
from smapkit.core.interfaces import KeyframeMap
from smapkit.core.types import Frame, PinholeCamera, SensorRig
from smapkit_plugins.trackers.groundtruth import (SPEC, GroundTruthTracker, GroundTruthTrackerConfig,
                                                 detect_corners, noise_of, simulate_vio_points)

CAMERA = PinholeCamera(320, 240, 250.0, 250.0, 159.5, 119.5)
DRAW_CAMERA = PinholeCamera(320, 240, 260.0, 240.0, 161.0, 118.0)  # fx != fy, cx != cy
NO_NOISE = dict(sigma_f=0.0, sigma_c=0.0, sigma_R=0.0, sigma_t=0.0, sigma_d=0.0, sigma_uv=0.0)


class Room:
    """Ray-cast RGB image and z-depth of a box room with a cell texture."""

    cell = 0.07

    def __init__(self) -> None:
        from smapkit.core.o3d import open3d

        self.o3d = o3d = open3d()
        box = o3d.geometry.TriangleMesh.create_box(4.0, 3.0, 5.0)
        box.translate((-2.0, -1.5, -1.0))
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
        self.table = np.random.default_rng(7).integers(0, 256, 4096).astype(np.uint8)

    def render(self, world_T_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rays = pinhole_rays(CAMERA, world_T_cam)
        t = self.scene.cast_rays(rays)["t_hit"].numpy()
        r = rays.numpy()
        hit = r[..., :3] + t[..., None] * r[..., 3:]
        depth = (t * (r[..., 3:] @ invert_pose(world_T_cam)[2, :3])).astype(np.float32)
        cells = np.floor((hit + 0.013) / self.cell).astype(np.int64)
        key = (cells[..., 0] * 73856093) ^ (cells[..., 1] * 19349663) ^ (cells[..., 2] * 83492791)
        gray = cv2.GaussianBlur(self.table[key % self.table.size], (0, 0), 0.8)  # a lens, not
        # exact steps: OpenCV's FAST non-maximum suppression drops corners with tied scores
        return np.repeat(gray[..., None], 3, axis=2), depth


@pytest.fixture(scope="module")
def room() -> Room:
    return Room()


def frame(room: Room, index: int, world_T_cam: np.ndarray | None, with_depth: bool = True,
          pose_for_image: np.ndarray | None = None) -> Frame:
    image, depth = room.render(world_T_cam if world_T_cam is not None else pose_for_image)
    return Frame(index, index * 50_000_000, image, CAMERA, gt_world_T_cam=world_T_cam,
                 gt_depth=depth if with_depth else None)


def run(room: Room, poses, **config) -> tuple[GroundTruthTracker, KeyframeMap, list]:
    tracker = GroundTruthTracker(GroundTruthTrackerConfig(**config))
    kmap = KeyframeMap()
    tracker.start(SensorRig(CAMERA), kmap)
    results = [tracker.track(frame(room, i, p)) for i, p in enumerate(poses)]
    tracker.finish()
    return tracker, kmap, results


def line_poses(n: int, step: float) -> list[np.ndarray]:
    """Cameras looking down +z at the far wall, moving along +x by ``step`` metres."""
    return [make_pose(np.eye(3), [step * i - 0.3, 0.1, 0.0]) for i in range(n)]


def test_spec():
    assert SPEC.name == "groundtruth" and SPEC.target is GroundTruthTracker
    assert SPEC.config is GroundTruthTrackerConfig
    cfg = GroundTruthTrackerConfig()
    assert (cfg.num_points, cfg.keyframe_distance) == (250, 0.1)
    assert (cfg.sigma_c, cfg.sigma_R, cfg.sigma_t, cfg.sigma_d, cfg.sigma_uv) == (0.1, 0.01, 0.005, 0.45, 3.0)


def test_keyframes_every_0_1_pose_distance_with_250_points(room):
    tracker, kmap, results = run(room, line_poses(9, 0.03))
    assert all(r.ok for r in results)
    assert [r.frame_index for r in results if r.keyframe is not None] == [0, 4, 8]
    for r in results:
        assert np.allclose(r.world_T_cam, line_poses(9, 0.03)[r.frame_index])
    for kf_id in kmap.ids():
        kf = kmap.get(kf_id)
        n = len(kf.observations)
        assert 240 <= n <= 250
        assert kf.observations.uv.shape == (n, 2) and kf.observations.landmark_ids.dtype == np.int64
        assert len(set(kf.observations.landmark_ids.tolist())) == n
    assert tracker.counts["dropped_points"] <= 30


def test_detect_corners_takes_the_strongest_with_valid_depth(room):
    image, depth = room.render(line_poses(1, 0.0)[0])
    depth[:, :160] = 0.0  # no depth on the left half
    uv = detect_corners(image, depth, 100)
    assert len(uv) == 100 and (uv[:, 0] >= 160).all()
    assert len(detect_corners(image, depth, 10_000)) > 250


def test_without_noise_points_are_the_ground_truth(room):
    pose = line_poses(1, 0.0)[0]
    _, kmap, _ = run(room, [pose], **NO_NOISE)
    obs = kmap.get(0).observations
    _, depth = room.render(pose)
    u, v = np.round(obs.uv).astype(int).T
    assert np.allclose(obs.uv, np.round(obs.uv), atol=1e-6)
    assert np.allclose(obs.depth, depth[v, u], atol=1e-5)
    assert np.allclose(obs.reproj_error, 0.0, atol=1e-4)


def _draws(n_draws: int, **sigmas):
    """``n_draws`` simulations of a 5x5 grid of points at 2-3 m; returns (uv0, d0, uv, d) stacks."""
    cfg = GroundTruthTrackerConfig(**{**NO_NOISE, **sigmas})
    rng = np.random.default_rng(1)
    g = np.linspace(20, 300, 5)
    uv0 = np.stack(np.meshgrid(g, g * 0.75), axis=-1).reshape(-1, 2)
    d0 = np.linspace(2.0, 3.0, len(uv0))
    pose = make_pose(so3_exp([0.1, -0.2, 0.3]), [1.0, 2.0, 3.0])
    out = [simulate_vio_points(uv0, d0, DRAW_CAMERA, pose, noise_of(cfg), rng) for _ in range(n_draws)]
    return uv0, d0, np.stack([o.uv for o in out]), np.stack([o.depth for o in out])


def _cam_points(uv, d):
    """Back-project (..., 2) pixels at depths (...) with the true intrinsics."""
    c = DRAW_CAMERA
    return np.stack([(uv[..., 0] - c.cx) / c.fx * d, (uv[..., 1] - c.cy) / c.fy * d, d], -1)


def test_noise_depth_and_pixels_match_their_sigmas():
    uv0, d0, uv, d = _draws(200, sigma_d=0.45)
    assert np.allclose(uv, uv0, atol=1e-9)
    assert np.std(d - d0) == pytest.approx(0.45, rel=0.1) and abs(np.mean(d - d0)) < 0.03
    uv0, d0, uv, d = _draws(200, sigma_uv=3.0)
    assert np.allclose(d, d0, atol=1e-9)
    assert np.std(uv - uv0, axis=(0, 1)) == pytest.approx([3.0, 3.0], rel=0.1)


def test_relative_depth_noise_grows_with_depth_and_gross_errors_hit_their_share():
    uv0, d0, uv, d = _draws(400, sigma_d_rel=0.03)
    rel = (d - d0) / d0
    assert np.std(rel) == pytest.approx(0.03, rel=0.1) and abs(np.mean(rel)) < 0.005
    _, d0, _, d = _draws(400, sigma_d=0.45, sigma_d_share=0.08)
    hit = np.abs(d - d0) > 1e-9
    assert hit.mean() == pytest.approx(0.08, abs=0.015)         # only their share is off ...
    assert np.std((d - d0)[hit]) == pytest.approx(0.45, rel=0.15)  # ... and those by sigma_d


def test_the_papers_noise_draws_as_it_always_did():
    """sigma_d_rel 0 and sigma_d_share 1 (the defaults) leave the paper's draws unchanged."""
    _, d0, _, d = _draws(3, sigma_d=0.45)
    rng = np.random.default_rng(1)
    expected = [d0 + rng.normal(0.0, 0.45, len(d0)) for _ in range(3)]   # the draws of the paper's model
    assert np.allclose(d, np.stack(expected))


@pytest.mark.parametrize("field, value", [("sigma_d_share", 1.5), ("sigma_d_rel", -0.1), ("num_points", 0)])
def test_a_noise_value_out_of_range_is_an_error_naming_it(field, value):
    with pytest.raises(ValueError, match=field):
        noise_of(GroundTruthTrackerConfig(**{field: value}))


def test_noise_pose_matches_its_sigmas():
    uv0, d0, uv, d = _draws(400, sigma_t=0.005)
    offsets = _cam_points(uv, d) - _cam_points(uv0, d0)  # (draws, points, 3), one dt per draw
    assert np.allclose(offsets, offsets[:, :1], atol=1e-9)
    assert np.std(offsets[:, 0], axis=0) == pytest.approx([0.005] * 3, rel=0.15)
    uv0, d0, uv, d = _draws(400, sigma_R=0.01)
    p0 = _cam_points(uv0, d0)
    rotvecs = []
    for q in _cam_points(uv, d):  # Kabsch: q = R p0, rotation about the camera centre
        U, _, Vt = np.linalg.svd(q.T @ p0)
        R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
        rotvecs.append([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    assert np.std(np.asarray(rotvecs) / 2, axis=0) == pytest.approx([np.deg2rad(0.01)] * 3, rel=0.15)


def test_noise_intrinsics_match_their_sigmas():
    uv0, d0, uv, _ = _draws(400, sigma_c=0.1)
    shift = uv - uv0  # u_obs = u0 - (cx' - cx): one shift per draw
    assert np.allclose(shift, shift[:, :1], atol=1e-9)
    assert np.std(shift[:, 0], axis=0) == pytest.approx([0.1, 0.1], rel=0.15)
    assert np.abs(shift.mean(axis=(0, 1))).max() < 0.03
    uv0, d0, uv, _ = _draws(400, sigma_f=0.1)
    c = np.array([DRAW_CAMERA.cx, DRAW_CAMERA.cy])
    ratio = ((uv - c) * (uv0 - c)).sum(axis=1) / ((uv0 - c) ** 2).sum(axis=0)  # f / f' per draw
    f_noisy = np.array([DRAW_CAMERA.fx, DRAW_CAMERA.fy]) / ratio
    assert np.std(f_noisy - [DRAW_CAMERA.fx, DRAW_CAMERA.fy], axis=0) == pytest.approx([0.1, 0.1], rel=0.15)
    assert np.abs(np.mean(f_noisy - [DRAW_CAMERA.fx, DRAW_CAMERA.fy], axis=0)).max() < 0.03


def test_reprojection_errors_are_residuals_under_the_noisy_camera(room):
    # the paper's sigmas: pose and intrinsics noise move points well under a pixel, so the
    # pipeline's 2 px filter keeps the paper's points (the 3 px pixel noise is invisible to it)
    tracker, kmap, _ = run(room, line_poses(5, 0.03))
    err = np.concatenate([kmap.get(k).observations.reproj_error for k in kmap.ids()])
    assert len(err) > 400 and (err <= 2.0).mean() > 0.99 and err.mean() < 1.0
    # a large pose noise shows up in the residuals
    _, kmap, _ = run(room, line_poses(2, 0.03), sigma_R=1.0, sigma_t=0.05)
    err = np.concatenate([kmap.get(k).observations.reproj_error for k in kmap.ids()])
    assert err.mean() > 2.0


def test_overlapping_keyframes_share_landmarks(room):
    poses = line_poses(3, 0.1) + [make_pose(so3_exp([0.0, np.pi / 2, 0.0]), [0.0, 0.1, 1.5])]
    tracker, kmap, results = run(room, poses)
    assert kmap.ids() == [0, 1, 2, 3]
    assert kmap.covisibility(0).get(1, 0) > 150  # 10 cm apart, same wall
    assert kmap.covisibility(0).get(2, 0) > 120
    assert kmap.covisibility(1).get(2, 0) > kmap.covisibility(0).get(2, 0) * 0.8
    assert len(kmap.get(3).observations) > 200
    assert sum(kmap.covisibility(3).values()) < 10  # looks at the side wall
    # matched landmarks project where the corner was found: small error without noise
    _, kmap, _ = run(room, poses[:2], **NO_NOISE)
    obs = kmap.get(1).observations
    shared = np.isin(obs.landmark_ids, kmap.get(0).observations.landmark_ids)
    assert shared.sum() > 60 and obs.reproj_error[shared].max() <= 3.0 + 1e-6


def test_same_seed_same_points_other_seed_other_points(room):
    poses = line_poses(1, 0.0)
    a = run(room, poses, seed=3)[1].get(0).observations
    b = run(room, poses, seed=3)[1].get(0).observations
    c = run(room, poses, seed=4)[1].get(0).observations
    assert np.array_equal(a.uv, b.uv) and np.array_equal(a.depth, b.depth)
    assert not np.allclose(a.depth[:200], c.depth[:200])


def test_reported_pose_noise_matches_its_sigmas_and_leaves_the_points_alone(room):
    poses = line_poses(40, 0.01)
    exact, kmap_exact, _ = run(room, poses, keyframe_distance=0.0)
    noisy, kmap, results = run(room, poses, keyframe_distance=0.0, pose_sigma_t=0.02, pose_sigma_deg=0.5)
    errors = [invert_pose(p) @ r.world_T_cam for p, r in zip(poses, results)]
    dt = np.stack([e[:3, 3] for e in errors])
    angle = np.rad2deg(np.stack([cv2.Rodrigues(e[:3, :3])[0][:, 0] for e in errors]))
    assert dt.std() == pytest.approx(0.02, rel=0.3) and angle.std() == pytest.approx(0.5, rel=0.3)
    first, first_exact = kmap.get(0), kmap_exact.get(0)
    assert np.allclose(first.world_T_cam, results[0].world_T_cam)          # the MVS sees the error
    assert np.allclose(first.gt_world_T_cam, poses[0])                      # the scoring does not
    assert np.array_equal(first.observations.uv, first_exact.observations.uv)
    assert np.array_equal(first.observations.depth, first_exact.observations.depth)
    with pytest.raises(SmapkitError, match="pose_sigma_t"):
        GroundTruthTracker(GroundTruthTrackerConfig(pose_sigma_t=-1.0))


def test_frames_without_ground_truth_are_carried_and_counted(room):
    poses = line_poses(4, 0.05)
    tracker = GroundTruthTracker(GroundTruthTrackerConfig())
    kmap = KeyframeMap()
    tracker.start(SensorRig(CAMERA), kmap)
    r0 = tracker.track(frame(room, 0, None, pose_for_image=poses[0]))
    assert not r0.ok and np.allclose(r0.world_T_cam, np.eye(4)) and r0.keyframe is None
    r1 = tracker.track(frame(room, 1, poses[1]))
    r2 = tracker.track(frame(room, 2, None, pose_for_image=poses[2]))
    assert r1.ok and r1.keyframe is not None
    assert not r2.ok and np.allclose(r2.world_T_cam, poses[1]) and r2.keyframe is None
    r3 = tracker.track(frame(room, 3, poses[3], with_depth=False))
    assert r3.keyframe is not None and len(r3.keyframe.observations) == 0
    tracker.finish()
    assert tracker.counts["no_gt_pose"] == 2 and tracker.counts["no_gt_depth"] == 1


def test_a_dataset_without_ground_truth_is_an_error(room):
    image, _ = room.render(np.eye(4))
    tracker = GroundTruthTracker(GroundTruthTrackerConfig(max_leading_without_gt=3))
    tracker.start(SensorRig(CAMERA), KeyframeMap())
    tracker.track(Frame(0, 0, image, CAMERA))
    with pytest.raises(SmapkitError, match="ground-truth pose"):
        tracker.track(Frame(1, 1, image, CAMERA))
        tracker.track(Frame(2, 2, image, CAMERA))
    short = GroundTruthTracker(GroundTruthTrackerConfig())
    short.start(SensorRig(CAMERA), KeyframeMap())
    short.track(Frame(0, 0, image, CAMERA))
    with pytest.raises(SmapkitError, match="ground-truth pose"):
        short.finish()


def test_config_is_a_plain_dataclass():
    for f in dataclasses.fields(GroundTruthTrackerConfig):
        assert f.type in ("int", "float", "str", "bool", int, float, str, bool)
