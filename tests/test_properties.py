"""Property-based tests (hypothesis): geometry round trips, the row parsers of the loaders
and run outputs, and invariances of the metrics."""
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from smapkit.datasets.base import SkipCounter
from smapkit.datasets.tables import read_table
from smapkit.core.errors import DataError
from smapkit.io.trajectory import read_trajectory, read_tum_trajectory, timestamp_ns, write_tum_trajectory
from smapkit.evaluation.depth import depth_metrics
from smapkit.evaluation.mesh import mesh_metrics
from smapkit.evaluation.trajectory import ate
from smapkit.core.geometry import (backproject, invert_pose, make_pose, project, quat_to_rotation, rotation_to_quat,
                              so3_exp, transform_points)
from smapkit.core.types import PinholeCamera

# derandomize: the same examples on every run, so CI never fails on a case found by chance (the
# timestamp test once drew 1E1000000, which the parser then failed with decimal.Overflow)
SETTINGS = settings(max_examples=60, deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
FILE_SETTINGS = settings(SETTINGS, max_examples=25)  # each example writes a file
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
rotvec = arrays(np.float64, 3, elements=st.floats(-3.0, 3.0))
translation = arrays(np.float64, 3, elements=finite)


@st.composite
def poses(draw):
    return make_pose(so3_exp(draw(rotvec)), draw(translation))


@st.composite
def cameras(draw):
    w, h = draw(st.integers(8, 640)), draw(st.integers(8, 480))
    f = draw(st.floats(0.3, 3.0)) * w
    return PinholeCamera(w, h, f, f * draw(st.floats(0.8, 1.25)), draw(st.floats(0.3, 0.7)) * w,
                         draw(st.floats(0.3, 0.7)) * h)


# ------------------------------------------------------------------ geometry

@SETTINGS
@given(poses(), arrays(np.float64, (5, 3), elements=finite))
def test_pose_inverse_round_trip(T, points):
    Ti = invert_pose(T)
    np.testing.assert_allclose(T @ Ti, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(invert_pose(Ti), T, atol=1e-9)
    np.testing.assert_allclose(transform_points(Ti, transform_points(T, points)), points, atol=1e-7)


@SETTINGS
@given(rotvec)
def test_quaternion_round_trip(omega):
    R = so3_exp(omega)
    np.testing.assert_allclose(quat_to_rotation(rotation_to_quat(R[None]))[0], R, atol=1e-9)


@SETTINGS
@given(cameras(), st.integers(0, 2**31))
def test_projection_and_back_projection_round_trip(camera, seed):
    depth = np.random.default_rng(seed).uniform(0.1, 50.0, (camera.height, camera.width)).astype(np.float32)
    pts = backproject(depth, camera)
    uv, z = project(pts, camera)
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-6)
    np.testing.assert_allclose(z, depth.ravel(), rtol=1e-6)


@SETTINGS
@given(cameras(), st.integers(4, 1280), st.integers(4, 960), st.floats(-0.5, 640.0), st.floats(-0.5, 480.0))
def test_scaled_camera_maps_pixel_centres_consistently(camera, w, h, u, v):
    """A pixel position maps like (u + 0.5) * s - 0.5 and scaling back restores the camera."""
    scaled = camera.scaled(w, h)
    ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy])
    u2 = (u + 0.5) * w / camera.width - 0.5
    v2 = (v + 0.5) * h / camera.height - 0.5
    np.testing.assert_allclose([(u2 - scaled.cx) / scaled.fx, (v2 - scaled.cy) / scaled.fy], ray,
                               rtol=1e-9, atol=1e-9)
    back = scaled.scaled(camera.width, camera.height)
    np.testing.assert_allclose([back.fx, back.fy, back.cx, back.cy], [camera.fx, camera.fy, camera.cx, camera.cy],
                               rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------ row parsers

timestamps_ns = st.lists(st.integers(0, 2**62), min_size=1, max_size=20, unique=True).map(sorted)


@FILE_SETTINGS
@given(timestamps_ns, st.data())
def test_tum_rows_round_trip_exactly(tmp_path_factory, ts, data):
    T = np.stack([data.draw(poses()) for _ in ts])
    path = tmp_path_factory.mktemp("tum") / "t.txt"
    write_tum_trajectory(path, ts, T)
    ts2, T2 = read_tum_trajectory(path)
    assert ts2.tolist() == ts                                   # integer ns survive the text
    np.testing.assert_allclose(T2, T, atol=1e-6)


@FILE_SETTINGS
@given(timestamps_ns, st.data())
def test_euroc_rows_parse_to_the_written_poses(tmp_path_factory, ts, data):
    T = np.stack([data.draw(poses()) for _ in ts])
    q = rotation_to_quat(T[:, :3, :3])
    rows = [f"{t}," + ",".join(repr(float(v)) for v in (*P[:3, 3], qq[3], *qq[:3])) for t, P, qq in zip(ts, T, q)]
    path = tmp_path_factory.mktemp("euroc") / "data.csv"
    path.write_text("#timestamp,x,y,z,qw,qx,qy,qz\n" + "\n".join(rows) + "\n")
    ts2, T2 = read_trajectory(path)
    assert ts2.tolist() == ts
    np.testing.assert_allclose(T2, T, atol=1e-9)


@FILE_SETTINGS
@given(st.lists(st.lists(st.integers(-10**6, 10**6), min_size=3, max_size=5), min_size=1, max_size=15),
       st.sampled_from([",", " ", "\t"]), st.integers(0, 2))
def test_read_table_keeps_every_full_row_and_only_forgives_a_short_last_one(tmp_path_factory, rows, sep, cut):
    lines = [sep.join(str(v) for v in r) for r in rows]
    text = "# header\n" + "\n".join(lines) + "\n"
    if cut:
        text = text.rstrip("\n") + "\n" + sep.join(["7"] * (3 - cut)) + "\n"  # a row cut short at the end
    path = tmp_path_factory.mktemp("table") / "t.csv"
    path.write_text(text)
    skips = SkipCounter("t")
    table = read_table(path, 3, skips, delimiter=None if sep != "," else ",")
    assert [[int(v) for v in r] for r in table.rows] == rows
    assert skips.counts == ({"truncated last row of t.csv": 1} if cut else {})


@SETTINGS
@given(st.text(alphabet="0123456789.-eE+naif", min_size=1, max_size=12))
@example("1E1000000")
@example("-1e20")
def test_timestamp_parser_is_exact_or_refuses(text):
    from decimal import Decimal, InvalidOperation

    try:
        expected = Decimal(text)
        ok = expected.is_finite()
    except InvalidOperation:
        ok = False
    if ok:
        if not expected.is_zero() and expected.adjusted() >= 21:     # 1e30 ns and more: refused
            with pytest.raises(DataError, match="out of range"):
                timestamp_ns(text, "f", 1)
            return
        assert timestamp_ns(text, "f", 1) == int((expected * 10**9).to_integral_value())
    else:
        with pytest.raises(DataError, match="timestamp"):
            timestamp_ns(text, "f", 1)


# ------------------------------------------------------------------ metric invariances

depth_maps = arrays(np.float64, (6, 7), elements=st.one_of(st.just(0.0), st.floats(0.2, 20.0)))


@SETTINGS
@given(depth_maps, depth_maps, st.floats(0.1, 10.0))
def test_depth_metrics_scale_with_both_maps(pred, gt, s):
    assume(((pred > 0) & (gt > 1e-3) & (s * gt > 1e-3)).any())
    valid = (pred > 0) & (gt > 0)
    ratio = np.maximum(pred[valid] / gt[valid], gt[valid] / pred[valid])
    # a ratio exactly on a delta threshold (16 / 20 = 1 / 1.25) falls either side after scaling by rounding
    assume(not any(np.isclose(ratio, t, rtol=1e-9, atol=0).any() for t in (1.05, 1.10, 1.25)))
    a, b = depth_metrics(pred, gt), depth_metrics(s * pred, s * gt)
    for key in ("abs_rel", "sq_rel"):  # sq_rel = mean((p-g)^2 / g) scales with s
        factor = s if key == "sq_rel" else 1.0
        assert b[key] == pytest.approx(a[key] * factor, rel=1e-6, abs=1e-12)
    assert b["abs_diff"] == pytest.approx(s * a["abs_diff"], rel=1e-6, abs=1e-12)
    assert b["rmse"] == pytest.approx(s * a["rmse"], rel=1e-6, abs=1e-12)
    for key in (k for k in a if k.startswith("delta")):
        assert b[key] == pytest.approx(a[key], abs=1e-12)


@SETTINGS
@given(arrays(np.float64, (30, 3), elements=st.floats(-2, 2)), arrays(np.float64, (25, 3), elements=st.floats(-2, 2)),
       st.randoms(use_true_random=False))
def test_mesh_metrics_ignore_the_order_of_points(pred, gt, rnd):
    p, g = list(range(len(pred))), list(range(len(gt)))
    rnd.shuffle(p)
    rnd.shuffle(g)
    a, b = mesh_metrics(pred, gt), mesh_metrics(pred[p], gt[g])
    for key in a:
        assert b[key] == pytest.approx(a[key], abs=1e-12)


@SETTINGS
@given(poses(), st.integers(0, 2**31))
def test_ate_ignores_a_rigid_change_of_the_estimate_frame(frame, seed):
    rng = np.random.default_rng(seed)
    n = 30
    u = np.linspace(0, 3, n)
    gt = np.stack([make_pose(so3_exp([0.1 * k, 0.3 * np.sin(k), 0.0]), [np.cos(k), np.sin(2 * k), 0.2 * k])
                   for k in u])
    est = gt.copy()
    est[:, :3, 3] += rng.normal(0, 0.01, (n, 3))
    ts = np.arange(n, dtype=np.int64) * 50_000_000
    moved = np.einsum("ij,njk->nik", frame, est)
    a, b = ate(ts, est, ts, gt, align="se3"), ate(ts, moved, ts, gt, align="se3")
    assert b["ate_rmse_m"] == pytest.approx(a["ate_rmse_m"], rel=1e-6, abs=1e-9)
