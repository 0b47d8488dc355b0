import json
import subprocess
import sys

import numpy as np
import pytest

from smapkit.evaluate import main
from smapkit.evaluation import GroundTruth, score_run
from smapkit.io.depth import KeyframeRecord, write_depth_png, write_keyframe
from smapkit.io.ply import write_mesh_ply
from smapkit.io.trajectory import write_tum_trajectory
from smapkit.core.geometry import make_pose, so3_exp
from smapkit.core.types import Mesh, PinholeCamera

DEPTH_KEYS = {"abs_diff", "abs_rel", "sq_rel", "rmse", "rmse_log", "delta_1.05", "delta_1.10",
              "delta_1.25"}
MESH_KEYS = {"accuracy_m", "completeness_m", "chamfer_m", "precision", "recall", "fscore",
             "threshold_m"}


def unit_cube_mesh():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return Mesh(v, np.array([t for a, b, c, e in quads for t in ((a, b, c), (a, c, e))]))


def cube_grid(h=0.01):
    g = np.arange(int(round(1 / h)) + 1) * h
    a, b = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    faces = []
    for axis in range(3):
        for value in (0.0, 1.0):
            p = np.empty((a.size, 3))
            rest = [k for k in range(3) if k != axis]
            p[:, axis], p[:, rest[0]], p[:, rest[1]] = value, a, b
            faces.append(p)
    return np.concatenate(faces)


def look_at(eye, target):
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return make_pose(np.stack([x, np.cross(z, x), z], axis=1), eye)


def scene(n=30):
    ts = 10**12 + np.arange(n, dtype=np.int64) * 50_000_000
    eyes = [[0.5 + 2.5 * np.cos(a), 0.5 + 2.5 * np.sin(a), 0.8 + 0.1 * np.sin(3 * a)]
            for a in np.linspace(0, 1.5, n)]
    gt = np.stack([look_at(np.array(e), np.array([0.5, 0.5, 0.5])) for e in eyes])
    return ts, gt


def to_estimate_frame(gt_poses, S, s=1.0):
    """Poses in a world that is ``est_T_gt`` = S (rigid) with positions scaled by s."""
    est = np.einsum("ij,njk->nik", S, gt_poses)
    est[:, :3, 3] *= s
    return est


def test_score_run_all_groups_with_alignment():
    ts, gt_poses = scene()
    S = make_pose(so3_exp([0.1, -0.3, 1.2]), [2.0, -1.0, 0.3])   # est_T_gt
    est_poses = to_estimate_frame(gt_poses, S)
    cam = PinholeCamera(16, 12, 12.0, 12.0, 7.5, 5.5)
    rng = np.random.default_rng(0)
    gt_depth = {int(t): rng.uniform(0.5, 4.0, (12, 16)).astype(np.float32) for t in ts[::5]}
    kfs = [KeyframeRecord(t, d * 1.1, est_poses[i * 5], cam, d.copy())
           for i, (t, d) in enumerate(gt_depth.items())]
    cube = unit_cube_mesh()
    mesh_est = Mesh(cube.vertices @ S[:3, :3].T + S[:3, 3], cube.triangles)
    gt = GroundTruth(trajectory=(ts, gt_poses), depth_by_ts=gt_depth, points=cube_grid(0.01),
                     cameras=cam, camera_poses=gt_poses[::3])
    out = score_run((ts, est_poses), kfs, mesh_est, gt, mesh_samples=20_000)
    assert set(out) == {"trajectory", "map_poses", "depth", "depth_fused", "mesh"}
    assert out["map_poses"]["keyframes"] == len(kfs) and out["map_poses"]["ate_rmse_m"] < 1e-9
    tr = out["trajectory"]
    assert tr["ate_rmse_m"] < 1e-9 and tr["align"] == "se3" and tr["scale"] == 1.0
    assert tr["rpe_trans_rmse_m"] < 1e-9 and tr["matched"] == len(ts)
    assert DEPTH_KEYS <= set(out["depth"]) and out["depth"]["frames"] == len(kfs)
    assert out["depth"]["abs_rel"] == pytest.approx(0.1, rel=1e-4)
    assert out["depth"]["delta_1.05"] == 0.0 and out["depth"]["delta_1.25"] == 1.0
    assert out["depth_fused"]["abs_diff"] == 0.0
    m = out["mesh"]
    assert MESH_KEYS <= set(m) and m["align"] == "se3"
    assert m["accuracy_m"] < 0.005 and m["fscore"] > 0.99
    # without moving the mesh into the GT frame it is far off
    far = score_run((ts, est_poses), None, mesh_est, gt, mesh_samples=5_000, apply_alignment=False)
    assert set(far) == {"trajectory", "mesh"} and far["mesh"]["fscore"] < 0.1


def test_score_run_sim3_scales_depth_and_omits_missing_groups():
    ts, gt_poses = scene()
    est_poses = to_estimate_frame(gt_poses, np.eye(4), s=0.5)
    cam = PinholeCamera(4, 3, 3.0, 3.0, 1.5, 1.0)
    d = np.full((3, 4), 2.0, np.float32)
    kfs = [KeyframeRecord(int(ts[0]), d * 0.5, est_poses[0], cam, None),
           KeyframeRecord(int(ts[1]), d, est_poses[1], cam, None)]  # no GT depth: skipped
    gt = GroundTruth(trajectory=(ts, gt_poses), depth_by_ts={int(ts[0]): d})
    out = score_run((ts, est_poses), kfs, None, gt, align="sim3")
    assert out["trajectory"]["scale"] == pytest.approx(2.0) and out["trajectory"]["ate_rmse_m"] < 1e-9
    assert out["depth"]["abs_diff"] == pytest.approx(0.0, abs=1e-6) and out["depth"]["frames"] == 1
    assert set(out) == {"trajectory", "depth"}
    assert score_run(None, kfs, unit_cube_mesh(), GroundTruth()) == {}


def test_map_poses_scores_the_fused_poses_not_the_final_trajectory():
    """A perfect final trajectory, keyframes fused at poses 2 % too large about the first
    (a real-time map fused before a refinement): the map's group sees it, the trajectory's not."""
    ts, gt_poses = scene()
    S = make_pose(so3_exp([0.0, 0.2, -0.7]), [1.0, 0.5, 0.0])
    est_poses = to_estimate_frame(gt_poses, S)
    fused = est_poses[::3].copy()
    fused[:, :3, 3] = fused[0, :3, 3] + 1.02 * (fused[:, :3, 3] - fused[0, :3, 3])
    cam = PinholeCamera(4, 3, 3.0, 3.0, 1.5, 1.0)
    depth = np.ones((3, 4), np.float32)
    kfs = [KeyframeRecord(int(t), depth, P, cam, None) for t, P in zip(ts[::3][::-1], fused[::-1])]  # fusion order
    out = score_run((ts, est_poses), kfs, None, GroundTruth(trajectory=(ts, gt_poses)))
    assert out["trajectory"]["ate_rmse_m"] < 1e-9
    m = out["map_poses"]
    assert m["keyframes"] == len(kfs)
    assert m["sim3_scale"] == pytest.approx(1 / 1.02, rel=1e-6) and m["sim3_ate_rmse_m"] < 1e-9
    spread = np.linalg.norm(gt_poses[::3, :3, 3] - gt_poses[0, :3, 3], axis=1)
    assert m["ate_rmse_m"] == pytest.approx(0.02 * np.sqrt(np.mean(spread ** 2)), rel=1e-6)
    # fewer than 3 keyframes matched in time: no group
    assert "map_poses" not in score_run((ts, est_poses), kfs[:2], None, GroundTruth(trajectory=(ts, gt_poses)))


# ------------------------------------------------------------------------------- CLI

def run_cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_cli_trajectory_mode(tmp_path, capsys):
    ts, gt_poses = scene()
    est = to_estimate_frame(gt_poses, make_pose(so3_exp([0, 0, 0.5]), [1, 0, 0]))
    est[:, 0, 3] += np.linspace(0, 0.02, len(ts))  # a small drift
    write_tum_trajectory(tmp_path / "est.txt", ts, est)
    write_tum_trajectory(tmp_path / "gt.txt", ts, gt_poses)
    out = tmp_path / "metrics.json"
    rc, stdout, err = run_cli(capsys, "--trajectory", tmp_path / "est.txt", "--gt-trajectory",
                              tmp_path / "gt.txt", "--align", "se3", "--out", out)
    assert rc == 0, err
    assert "[trajectory]" in stdout and "ate_rmse_m" in stdout
    tr = json.loads(out.read_text())["trajectory"]
    assert 0 < tr["ate_rmse_m"] < 0.02 and tr["align"] == "se3" and tr["matched"] == len(ts)


def test_cli_mesh_and_depth_modes(tmp_path, capsys):
    cube = unit_cube_mesh()
    write_mesh_ply(tmp_path / "pred.ply", Mesh(cube.vertices + [0.1, 0, 0], cube.triangles))
    write_mesh_ply(tmp_path / "gt_mesh.ply", cube)
    write_mesh_ply(tmp_path / "gt_points.ply", Mesh(cube_grid(0.005), np.zeros((0, 3), int)))
    rc, stdout, err = run_cli(capsys, "--mesh", tmp_path / "pred.ply", "--gt-points",
                              tmp_path / "gt_points.ply", "--samples", 50_000, "--out",
                              tmp_path / "m.json")
    assert rc == 0, err
    m = json.loads((tmp_path / "m.json").read_text())["mesh"]
    # closed form for a unit cube shifted by 0.1 m: accuracy 0.033556, precision 0.665 at 5 cm
    assert 0.03355 <= m["accuracy_m"] <= 0.0356 and m["precision"] == pytest.approx(0.665, abs=0.015)
    rc, _, err = run_cli(capsys, "--mesh", tmp_path / "pred.ply", "--gt-mesh",
                         tmp_path / "gt_mesh.ply", "--samples", 20_000, "--threshold", 0.2,
                         "--out", tmp_path / "m2.json")
    assert rc == 0, err
    m2 = json.loads((tmp_path / "m2.json").read_text())["mesh"]
    assert m2["threshold_m"] == 0.2 and m2["precision"] == pytest.approx(1.0, abs=0.01)

    cam = PinholeCamera(8, 6, 8.0, 8.0, 3.5, 2.5)
    gt_dir = tmp_path / "gt_depth"
    for i, ts in enumerate([5_000, 6_000, 7_000]):
        d = np.full((6, 8), 1.0 + i, np.float32)
        write_keyframe(tmp_path / "keyframes", ts, d * 1.02, np.eye(4), cam, fused_depth=d)
        if ts != 7_000:  # one keyframe without ground truth
            write_depth_png(gt_dir / f"{ts}.png", d)
    rc, stdout, err = run_cli(capsys, "--depth-dir", tmp_path / "keyframes", "--gt-depth-dir",
                              gt_dir, "--max-depth", 3, "--out", tmp_path / "d.json")
    assert rc == 0, err
    res = json.loads((tmp_path / "d.json").read_text())
    assert res["depth"]["abs_rel"] == pytest.approx(0.02, abs=1e-3) and res["depth"]["frames"] == 2
    assert res["depth"]["delta_1.05"] == 1.0 and res["depth_fused"]["abs_diff"] < 1e-3


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "bad.txt").write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0\n")
    (tmp_path / "ok.txt").write_text("1.0 0 0 0 0 0 0 1\n")
    cases = [
        ([], "nothing to evaluate"),
        (["--trajectory", tmp_path / "no.txt", "--gt-trajectory", tmp_path / "ok.txt"], "no.txt"),
        (["--trajectory", tmp_path / "bad.txt", "--gt-trajectory", tmp_path / "ok.txt"], "bad.txt:2"),
        (["--trajectory", tmp_path / "ok.txt"], "--gt-trajectory is required"),
        (["--trajectory", tmp_path / "ok.txt", "--gt-trajectory", tmp_path / "ok.txt"], "need 3"),
        (["--align", "sim2"], "invalid choice"),
        (["--bogus"], "unrecognized"),
        (["--mesh", tmp_path / "ok.txt"], "not a PLY"),
        (["--mesh", tmp_path / "ok.txt", "--gt-trajectory", tmp_path / "ok.txt"], "--trajectory"),
    ]
    for argv, words in cases:
        rc, stdout, err = run_cli(capsys, *argv)
        assert rc == 2, (argv, err)
        assert err.startswith("error: ") and err.count("\n") == 1 and words in err, (argv, err)
        assert "Traceback" not in err


def test_module_entry_point(tmp_path):
    cli = [sys.executable, "-m", "smapkit.evaluate"]
    ok = subprocess.run(cli + ["--help"], capture_output=True, text=True)
    assert ok.returncode == 0 and "--gt-trajectory" in ok.stdout
    # a cut-off PLY: Open3D's own complaints must not leak around the one error line
    write_mesh_ply(tmp_path / "x.ply", unit_cube_mesh())
    data = (tmp_path / "x.ply").read_bytes()
    (tmp_path / "x.ply").write_bytes(data[:-20])
    bad = subprocess.run(cli + ["--mesh", str(tmp_path / "x.ply"), "--gt-points", str(tmp_path / "x.ply")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stdout == "" and bad.stderr.count("\n") == 1
    assert "x.ply" in bad.stderr and "truncated" in bad.stderr and "Traceback" not in bad.stderr
