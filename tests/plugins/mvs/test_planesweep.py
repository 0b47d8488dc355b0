"""Plane-sweep stereo on a rendered, textured box room with ground-truth depth.

The room (4 x 3 x 5 m, a box standing on the floor) is ray-cast with Open3D; each hit is
coloured by a procedural noise texture of its in-plane coordinates, except for one flat
grey rectangle on the back wall (the textureless region).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from smapkit.core.geometry import invert_pose, make_pose, pinhole_rays, raycast_depth, so3_exp
from smapkit.core.interfaces import MVSNet
from smapkit.core.types import DepthPrior, Keyframe, KeyframeWindow, Observations, PinholeCamera
from smapkit_plugins.mvs.planesweep import SPEC, PlaneSweep, PlaneSweepConfig

WIDTH, HEIGHT = 320, 240
CAMERA = PinholeCamera(WIDTH, HEIGHT, 250.0, 250.0, 159.5, 119.5)
FLAT = dict(x=(-0.9, 0.5), y=(-1.1, 0.1), z=4.0)  # flat grey rectangle on the back wall


def look_at(position, target) -> np.ndarray:
    """world_T_cam of an OpenCV camera (x right, y down, z forward) with world +y down."""
    position, target = np.asarray(position, float), np.asarray(target, float)
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return make_pose(np.stack([x, np.cross(z, x), z], axis=1), position)


class Room:
    """Ray-casts textured images and ground-truth depth of the box room."""

    def __init__(self) -> None:
        from scipy.ndimage import gaussian_filter

        from smapkit.core.o3d import open3d

        o3d = open3d()
        rng = np.random.default_rng(0)
        room = o3d.geometry.TriangleMesh.create_box(4.0, 3.0, 5.0).translate((-2.0, -1.5, -1.0))
        box = o3d.geometry.TriangleMesh.create_box(0.8, 1.0, 0.8).translate((0.5, 0.5, 1.8))
        self.scene = o3d.t.geometry.RaycastingScene()
        for mesh in (room, box):
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        # Noise texture over [-6, 6] m at 1 cm: fine grain plus coarser blobs.
        fine = gaussian_filter(rng.random((1200, 1200)), 1.2)
        coarse = gaussian_filter(rng.random((1200, 1200)), 6.0)
        tex = (fine - fine.mean()) / fine.std() + 0.7 * (coarse - coarse.mean()) / coarse.std()
        self.texture = np.clip(0.5 + 0.15 * tex, 0.0, 1.0)

    def render(self, world_T_cam: np.ndarray, noise: float = 1.0, seed: int = 0):
        """RGB uint8 image, GT depth (H, W) float32, flat-region mask (H, W) bool."""
        from scipy.ndimage import map_coordinates

        rays = pinhole_rays(CAMERA, world_T_cam)
        hit = self.scene.cast_rays(rays)
        r = rays.numpy().reshape(-1, 6)
        t = hit["t_hit"].numpy().reshape(-1)
        t = np.where(np.isfinite(t), t, 0.0)
        p = r[:, :3] + t[:, None] * r[:, 3:]
        axis = np.abs(hit["primitive_normals"].numpy().reshape(-1, 3)).argmax(1)
        ab = np.where(axis[:, None] == 0, p[:, [1, 2]], np.where(axis[:, None] == 1, p[:, [0, 2]], p[:, [0, 1]]))
        ab = ab + axis[:, None] * 1.3  # a different part of the texture per wall orientation
        gray = map_coordinates(self.texture, ((ab[:, 1] + 6) * 100, (ab[:, 0] + 6) * 100), order=1, mode="wrap")
        flat = ((axis == 2) & (np.abs(p[:, 2] - FLAT["z"]) < 1e-3) & (p[:, 0] > FLAT["x"][0])
                & (p[:, 0] < FLAT["x"][1]) & (p[:, 1] > FLAT["y"][0]) & (p[:, 1] < FLAT["y"][1]))
        gray[flat] = 0.55
        tint = np.array([[1.0, 0.9, 0.8], [0.8, 1.0, 0.9], [0.9, 0.8, 1.0]])[axis]
        rgb = gray[:, None] * tint * 255 + np.random.default_rng(seed).normal(0, noise, (len(gray), 3))
        rgb = np.clip(rgb, 0, 255).astype(np.uint8).reshape(HEIGHT, WIDTH, 3)
        depth = raycast_depth(self.scene, CAMERA, world_T_cam)
        return rgb, depth, flat.reshape(HEIGHT, WIDTH)


def keyframe(room: Room, i: int, world_T_cam: np.ndarray) -> Keyframe:
    rgb, depth, _ = room.render(world_T_cam, seed=i)
    return Keyframe(i, i, i * 10**8, rgb, CAMERA, world_T_cam, Observations.empty(), gt_depth=depth)


SOURCE_POSITIONS = [(0.25, 0.0, 0.0), (-0.25, 0.05, 0.0), (0.0, 0.2, 0.1), (0.1, -0.2, -0.1),
                    (-0.15, -0.1, 0.2), (0.2, 0.1, -0.2), (-0.2, 0.15, 0.15)]


@pytest.fixture(scope="module")
def scene():
    room = Room()
    ref_pose = look_at((0.0, 0.0, 0.0), (0.0, 0.0, 3.0))
    ref = keyframe(room, 0, ref_pose)
    sources = tuple(keyframe(room, i + 1, look_at(p, (0.0, 0.0, 3.0))) for i, p in enumerate(SOURCE_POSITIONS))
    _, _, flat = room.render(ref_pose)
    return KeyframeWindow(ref, sources), flat


def errors(pred, gt):
    valid = pred.depth > 0
    rel = np.abs(pred.depth - gt) / np.maximum(gt, 1e-6)
    good = valid & (rel < 0.05)
    return {"valid": valid.mean(), "median_rel": float(np.median(rel[valid])) if valid.any() else np.inf,
            "accurate": good.mean()}


@pytest.fixture(scope="module")
def default_prediction(scene):
    window, _ = scene
    return PlaneSweep(PlaneSweepConfig()).predict(window, None)


def test_spec_builds_an_mvsnet():
    assert SPEC.name == "planesweep" and SPEC.config is PlaneSweepConfig
    assert isinstance(SPEC.target(SPEC.config()), MVSNet)


def test_accurate_on_textured_room(scene, default_prediction):
    window, _ = scene
    pred = default_prediction
    assert pred.depth.shape == (HEIGHT, WIDTH) and pred.depth.dtype == np.float32
    assert pred.confidence.shape == (HEIGHT, WIDTH)
    assert pred.confidence.min() >= 0 and pred.confidence.max() <= 1
    assert np.all(pred.confidence[pred.depth == 0] == 0)
    e = errors(pred, window.reference.gt_depth)
    print("default", e)
    assert e["valid"] > 0.5
    assert e["median_rel"] < 0.02
    assert e["accurate"] > 0.45


def test_textureless_region_is_filtered(scene, default_prediction):
    from scipy.ndimage import binary_erosion

    _, flat = scene
    inner = binary_erosion(flat, iterations=4)
    assert inner.sum() > 1000
    share = (default_prediction.depth[inner] > 0).mean()
    print("valid share in flat region", share)
    assert share < 0.05
    # Without the filters the flat wall gets (meaningless) depths.
    loose = dataclasses.replace(PlaneSweepConfig(), min_texture=0.0, min_confidence=0.0, consistency="none")
    assert (PlaneSweep(loose).predict(scene[0], None).depth[inner] > 0).mean() > 0.5


def test_wrong_poses_make_it_worse(scene, default_prediction):
    window, _ = scene
    gt = window.reference.gt_depth
    good = errors(default_prediction, gt)
    rng = np.random.default_rng(1)
    perturbed = tuple(dataclasses.replace(s, world_T_cam=s.world_T_cam @ make_pose(
        so3_exp(rng.normal(0, 0.05, 3)), rng.normal(0, 0.1, 3))) for s in window.sources)
    poses = [s.world_T_cam for s in window.sources]
    swapped = tuple(dataclasses.replace(s, world_T_cam=poses[(i + 1) % len(poses)])
                    for i, s in enumerate(window.sources))
    net = PlaneSweep(PlaneSweepConfig())
    for name, sources in (("perturbed", perturbed), ("swapped", swapped)):
        bad = errors(net.predict(KeyframeWindow(window.reference, sources), None), gt)
        print(name, bad)
        assert bad["accurate"] < 0.5 * good["accurate"]


def test_prior_narrows_the_sweep(scene):
    from scipy.ndimage import gaussian_filter

    window, _ = scene
    gt = window.reference.gt_depth
    # A network-like prior: smooth, blurred across edges, off by up to ~8 %.
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    prior = gaussian_filter(gt, 3.0) * (1 + 0.08 * np.sin(u / 40.0) * np.cos(v / 30.0))
    cfg = dataclasses.replace(PlaneSweepConfig(), use_prior=True, num_planes=24)
    e = errors(PlaneSweep(cfg).predict(window, DepthPrior(depth=prior.astype(np.float32))), gt)
    print("prior", e)
    assert e["valid"] > 0.5 and e["median_rel"] < 0.01
    # A wrong prior (half the depth) keeps few pixels: the true depth lies outside its band.
    wrong = DepthPrior(depth=(gt * 0.5).astype(np.float32))
    assert (PlaneSweep(cfg).predict(window, wrong).depth > 0).mean() < 0.05


def test_a_finer_second_sweep_confirms_more_pixels_near_the_coarse_depth(scene):
    from scipy.ndimage import gaussian_filter

    window, _ = scene
    gt = window.reference.gt_depth
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    prior = DepthPrior(depth=(gaussian_filter(gt, 3.0) * (1 + 0.08 * np.sin(u / 40.0) * np.cos(v / 30.0)))
                       .astype(np.float32))
    base = dataclasses.replace(PlaneSweepConfig(), use_prior=True, prior_band=0.2, num_planes=8)
    coarse = PlaneSweep(base).predict(window, prior)
    fine = PlaneSweep(dataclasses.replace(base, refine_planes=5)).predict(window, prior)
    kept = fine.depth > 0
    print("kept: coarse", (coarse.depth > 0).mean(), "coarse to fine", kept.mean())
    assert kept.mean() > (coarse.depth > 0).mean() + 0.002            # the lower winning cost confirms more
    assert fine.confidence[kept].mean() > coarse.confidence[coarse.depth > 0].mean()
    assert (np.abs(fine.depth[kept] - gt[kept]) < 0.01 * gt[kept]).mean() > 0.9
    step = np.log(1.2 ** 2) / 7     # one coarse plane (log spacing over the +-20 % band)
    both = kept & (coarse.depth > 0)
    assert np.quantile(np.abs(np.log(fine.depth[both] / coarse.depth[both])), 0.99) < 1.5 * step
    with pytest.raises(ValueError, match="refine_planes=2"):
        PlaneSweep(dataclasses.replace(base, refine_planes=2))


def test_forward_backward_check(scene, default_prediction):
    window, _ = scene
    gt = window.reference.gt_depth
    fb = PlaneSweep(dataclasses.replace(PlaneSweepConfig(), consistency="fb")).predict(window, None)
    e, e0 = errors(fb, gt), errors(default_prediction, gt)
    print("fb", e)
    assert np.all(fb.depth[default_prediction.depth == 0] == 0)  # only removes pixels
    assert e["valid"] > 0.4 and e["median_rel"] <= e0["median_rel"] + 1e-3


def test_gray_images_few_sources_inverse_spacing(scene):
    window, _ = scene
    gray = lambda kf: dataclasses.replace(kf, image=kf.image.mean(axis=2).astype(np.uint8))  # noqa: E731
    small = KeyframeWindow(gray(window.reference), tuple(gray(s) for s in window.sources[:2]))
    cfg = dataclasses.replace(PlaneSweepConfig(), width=160, height=120, num_planes=48, spacing="inverse",
                              min_depth=1.0)
    pred = PlaneSweep(cfg).predict(small, None)
    e = errors(pred, window.reference.gt_depth)
    print("2 gray sources at 160x120, inverse-depth planes", e)
    assert pred.depth.shape == (HEIGHT, WIDTH)
    assert e["valid"] > 0.3 and e["median_rel"] < 0.03


def test_bad_inputs_are_named(scene):
    window, _ = scene
    with pytest.raises(ValueError, match="no source keyframes"):
        PlaneSweep().predict(KeyframeWindow(window.reference, ()), None)
    with pytest.raises(ValueError, match="spacing"):
        PlaneSweep(PlaneSweepConfig(spacing="linear"))
    with pytest.raises(ValueError, match="window"):
        PlaneSweep(PlaneSweepConfig(window=4))
    bad = dataclasses.replace(window.sources[0], image=window.sources[0].image[:100])
    with pytest.raises(ValueError, match="camera is 320x240"):
        PlaneSweep().predict(KeyframeWindow(window.reference, (bad,)), None)


def test_real_hololens_frames(shared_data):
    """Real hand-held RGB frames with sensor depth (deep-video-mvs sample, 540x360)."""
    from PIL import Image

    from smapkit.core.geometry import pose_distance

    root = shared_data / "hololens_office"
    names = sorted(p.name for p in (root / "images").iterdir())
    poses = np.loadtxt(root / "poses.txt").reshape(-1, 4, 4)
    camera = PinholeCamera.from_K(np.loadtxt(root / "K.txt"), 540, 360)

    def frame(i):
        image = np.array(Image.open(root / "images" / names[i]))
        depth = np.array(Image.open(root / "depth" / names[i])).astype(np.float32) / 1000.0
        return Keyframe(i, i, i, image, camera, poses[i], Observations.empty(), gt_depth=depth)

    ref = 40  # sources: the 7 lowest DeepVideoMVS penalties (t_opt = 0.25 m) among the others
    penalty = []
    for j in range(len(names)):
        combined, t, r = pose_distance(invert_pose(poses[ref]) @ poses[j])
        if combined >= 0.05:
            penalty.append((r * r + (5.0 if t < 0.25 else 1.0) * (t - 0.25) ** 2, j))
    window = KeyframeWindow(frame(ref), tuple(frame(j) for _, j in sorted(penalty)[:7]))
    pred = PlaneSweep().predict(window, None)
    gt = window.reference.gt_depth
    mask = (gt > 0.5) & (gt < 5.0)
    valid = mask & (pred.depth > 0)
    rel = np.abs(pred.depth[valid] - gt[valid]) / gt[valid]
    print("hololens frame 40: cover %.3f abs_rel %.3f abs_diff %.3f delta1.25 %.3f" % (
        valid.sum() / mask.sum(), rel.mean(), np.abs(pred.depth - gt)[valid].mean(), (rel < 0.25).mean()))
    assert valid.sum() / mask.sum() > 0.4
    assert rel.mean() < 0.06 and (rel < 0.25).mean() > 0.95
