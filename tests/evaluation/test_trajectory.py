import copy
import logging

import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.io.trajectory import read_trajectory
from smapkit.evaluation.trajectory import associate, ate, rpe, umeyama_alignment
from smapkit.core.geometry import make_pose, so3_exp


def random_rotation(rng):
    return so3_exp(rng.normal(size=3))


def test_umeyama_recovers_known_sim3():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    R, t, s = random_rotation(rng), np.array([1.0, -2.0, 0.5]), 2.5
    dst = s * src @ R.T + t
    R2, t2, s2 = umeyama_alignment(src, dst, with_scale=True)
    assert np.allclose(R2, R, atol=1e-10) and np.allclose(t2, t, atol=1e-10)
    assert s2 == pytest.approx(s, rel=1e-10)
    # rigid: scale stays 1, and on rigid data the transform is recovered
    R3, t3, s3 = umeyama_alignment(src, src @ R.T + t, with_scale=False)
    assert s3 == 1.0 and np.allclose(R3, R, atol=1e-10) and np.allclose(t3, t, atol=1e-10)


def test_umeyama_returns_a_rotation_for_mirrored_data():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(30, 3))
    dst = src * np.array([1.0, 1.0, -1.0])  # a reflection: best proper rotation, det +1
    R, _, _ = umeyama_alignment(src, dst, with_scale=False)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_umeyama_rejects_collinear_points():
    line = np.outer(np.arange(5.0), [1.0, 0.0, 0.0])
    with pytest.raises(SmapkitError):
        umeyama_alignment(line, line, with_scale=False)


def test_associate_nearest_with_tolerance_and_ties():
    a = np.array([0, 100, 205, 300, 1000])
    b = np.array([10, 95, 200, 250, 350])
    ia, ib = associate(a, b, max_diff_ns=20)
    # 0->10, 100->95, 205->200, 300: tie 250/350 is 50 away (too far), 1000: too far
    assert ia.tolist() == [0, 1, 2] and ib.tolist() == [0, 1, 2]
    ia, ib = associate(a, b, max_diff_ns=50)
    assert ia.tolist() == [0, 1, 2, 3] and ib.tolist() == [0, 1, 2, 3]  # tie -> earlier stamp
    # the shorter list is the query: swapped arguments give swapped indices
    ib2, ia2 = associate(b, a[:3], max_diff_ns=20)
    assert ia2.tolist() == [0, 1, 2] and ib2.tolist() == [0, 1, 2]


def make_traj(n=100, seed=0):
    rng = np.random.default_rng(seed)
    ts = np.arange(n, dtype=np.int64) * 50_000_000 + 1_000_000_000_000
    poses = np.stack([make_pose(so3_exp(0.3 * np.array([np.sin(i / 9), np.cos(i / 13), i / 50])),
                                [np.cos(i / 10), np.sin(i / 7), 0.02 * i]) for i in range(n)])
    return ts, poses, rng


def test_ate_after_sim3_and_se3():
    ts, gt, rng = make_traj()
    S = make_pose(random_rotation(rng), [3.0, 1.0, -2.0])
    s = 0.4
    est = gt.copy()
    est[:, :3, :3] = S[:3, :3] @ gt[:, :3, :3]
    est[:, :3, 3] = s * gt[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    m = ate(ts + 3_000_000, est, ts, gt, align="sim3")  # 3 ms clock offset is within tolerance
    assert m["ate_rmse_m"] < 1e-9 and m["matched"] == len(ts)
    assert m["scale"] == pytest.approx(1 / s) and m["align"] == "sim3"
    assert ate(ts, est, ts, gt, align="se3")["ate_rmse_m"] > 0.1
    assert ate(ts, gt, ts, gt, align="none")["ate_rmse_m"] == 0.0
    # a constant offset of 5 cm along x without alignment: every error is 0.05 m
    off = gt.copy()
    off[:, 0, 3] += 0.05
    m = ate(ts, off, ts, gt, align="none")
    assert m["ate_rmse_m"] == pytest.approx(0.05) and m["ate_median_m"] == pytest.approx(0.05)


def test_ate_needs_matches():
    ts, gt, _ = make_traj(10)
    with pytest.raises(SmapkitError, match="within"):
        ate(ts + 10**9 * 1000, gt, ts, gt)
    with pytest.raises(SmapkitError, match="unknown alignment"):
        ate(ts, gt, ts, gt, align="sim2")


def test_rpe_hand_case():
    ts, gt, _ = make_traj(20)
    est = gt.copy()
    est[10:, 1, 3] += 0.1  # one 10 cm jump along world y between frames 9 and 10
    m = rpe(ts, est, ts, gt, delta=1, align="none")
    assert m["rpe_pairs"] == 19
    # only the pair (9, 10) is off by 10 cm; rmse = sqrt(0.01 / 19)
    assert m["rpe_trans_rmse_m"] == pytest.approx(np.sqrt(0.01 / 19), rel=1e-9)
    assert m["rpe_rot_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    m5 = rpe(ts, est, ts, gt, delta=5, align="none")
    assert m5["rpe_pairs"] == 3 and m5["rpe_delta"] == 5  # pairs (0,5), (5,10), (10,15)


# ---------------------------------------------------------------- cross-check with evo

PAIRS = [("generated", "est_tum.txt", "gt_tum.txt"),       # made here: hold on every clone
         ("generated", "est_tum.txt", "gt_euroc.csv"),
         ("generated", "est_offset.txt", "gt_tum.txt"),
         ("shared", "freiburg1_xyz-rgbdslam.txt", "freiburg1_xyz-groundtruth.txt"),
         ("shared", "fr2_desk_ORB.txt", "fr2_desk_groundtruth.txt"),
         ("shared", "V102.txt", "V102_groundtruth.csv")]


@pytest.fixture(scope="module")
def generated_trajectories(tmp_path_factory):
    """Trajectory files with known noise, written with numpy and scipy (not smapkit's writer):
    a 20 s smooth path at 30 Hz as ground truth (TUM and EuRoC csv), and estimates with 2 cm /
    1 degree noise, 10 % of the rows missing, sub-millisecond time jitter, in another frame
    (``est_tum``) or also scaled by 1.7 (``est_offset``, for Sim3)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(11)
    folder = tmp_path_factory.mktemp("trajectories")
    t_ns = 1_300_000_000_000_000_000 + np.arange(600, dtype=np.int64) * 33_333_333
    u = np.linspace(0, 2 * np.pi, len(t_ns))
    xyz = np.stack([2 * np.cos(u), 1.5 * np.sin(2 * u), 0.3 * np.sin(3 * u) + 1.2], 1)
    rot = Rotation.from_euler("zyx", np.stack([u, 0.3 * np.sin(2 * u), 0.2 * np.cos(u)], 1))

    def tum(path, ts_ns, positions, rotations):
        q = rotations.as_quat()
        rows = [f"{t // 10**9}.{t % 10**9:09d} " + " ".join(f"{v:.9f}" for v in (*p, *qq))
                for t, p, qq in zip(ts_ns, positions, q)]
        path.write_text("# t x y z qx qy qz qw\n" + "\n".join(rows) + "\n")

    tum(folder / "gt_tum.txt", t_ns, xyz, rot)
    q = rot.as_quat()
    rows = [f"{t}," + ",".join(f"{v:.9f}" for v in (*p, qq[3], *qq[:3])) for t, p, qq in zip(t_ns, xyz, q)]
    (folder / "gt_euroc.csv").write_text("#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z\n" + "\n".join(rows) + "\n")
    keep = np.sort(rng.choice(len(t_ns), int(0.9 * len(t_ns)), replace=False))
    jitter = rng.integers(-400_000, 400_000, len(keep))
    noisy_rot = Rotation.from_rotvec(rng.normal(0, np.radians(1.0), (len(keep), 3))) * rot[keep]
    noisy_xyz = xyz[keep] + rng.normal(0, 0.02, (len(keep), 3))
    frame_R = Rotation.from_euler("xyz", [0.4, -1.1, 2.0])
    for name, scale in (("est_tum.txt", 1.0), ("est_offset.txt", 1.7)):
        tum(folder / name, t_ns[keep] + jitter, scale * frame_R.apply(noisy_xyz) + [3.0, -1.0, 0.5],
            frame_R * noisy_rot)
    return folder


def _evo_read(path):
    from evo.tools import file_interface

    traj = (file_interface.read_euroc_csv_trajectory(str(path)) if path.suffix == ".csv"
            else file_interface.read_tum_trajectory_file(str(path)))
    # smapkit keeps the first row of a repeated timestamp (V102.txt has 4, fr2_desk GT 1);
    # give evo the same rows so both score the same data.
    keep = np.ones(traj.num_poses, bool)
    keep[1:] = np.diff(traj.timestamps) > 0
    traj.reduce_to_ids(np.nonzero(keep)[0])
    return traj


@pytest.mark.parametrize("where,est_name,gt_name", PAIRS)
def test_agrees_with_evo(where, est_name, gt_name, request, caplog):
    from evo.core import metrics, sync   # the [test] extra installs evo: missing is an error, not a skip

    folder = (request.getfixturevalue("generated_trajectories") if where == "generated"
              else request.getfixturevalue("shared_data") / "trajectories")
    with caplog.at_level(logging.ERROR):
        est_ts, est_poses = read_trajectory(folder / est_name)
        gt_ts, gt_poses = read_trajectory(folder / gt_name)
    evo_est, evo_gt = _evo_read(folder / est_name), _evo_read(folder / gt_name)
    for align in ("se3", "sim3"):
        ref, est = sync.associate_trajectories(evo_gt, evo_est, max_diff=0.01)
        est = copy.deepcopy(est)
        _, _, evo_scale = est.align(ref, correct_scale=align == "sim3")
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        ours = ate(est_ts, est_poses, gt_ts, gt_poses, align=align, max_diff_s=0.01)
        assert ours["matched"] == ref.num_poses
        # fr2_desk has one exact tie in time (1.65 ms each way) that evo's float seconds
        # break the other way (smapkit compares integer ns); its effect is below 1e-7.
        assert ours["scale"] == pytest.approx(evo_scale, abs=1e-6)
        for key, stat in (("ate_rmse_m", metrics.StatisticsType.rmse),
                          ("ate_mean_m", metrics.StatisticsType.mean),
                          ("ate_median_m", metrics.StatisticsType.median)):
            assert ours[key] == pytest.approx(ape.get_statistic(stat), abs=1e-6), (align, key)

        ours_rpe = rpe(est_ts, est_poses, gt_ts, gt_poses, delta=1, align=align)
        rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, delta=1)
        rpe_t.process_data((ref, est))
        rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=1)
        rpe_r.process_data((ref, est))
        assert ours_rpe["rpe_trans_rmse_m"] == pytest.approx(
            rpe_t.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
        assert ours_rpe["rpe_rot_rmse_deg"] == pytest.approx(
            rpe_r.get_statistic(metrics.StatisticsType.rmse), abs=1e-4)
