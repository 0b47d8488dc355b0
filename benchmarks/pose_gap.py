"""Does the tracker's pose error at fusion explain a run's mesh? Its keyframe depth fused again at its own poses and at the ground truth's.

    python benchmarks/pose_gap.py RUN_DIR [RUN_DIR ...] [--name pose_gap] [--note TEXT]

For each finished run folder of a dataset with ground-truth poses (``python -m smapkit ...``
with a tracker such as ``gtsam_vio``), the keyframe depth maps it wrote (``keyframes/``) are
fused twice with the run's fuser (grey colour, every pixel at weight 1): at the poses the run
fused them at, and at the ground-truth poses carried into the run's frame by the run's
trajectory alignment (the inverse of ``gt_T_est``, SE3), so that the scorer aligns both meshes
alike. Both are scored like the run (``smapkit.evaluate``). If fusing at the true poses does not
raise mesh F, the gap to ground-truth tracking is in the depth itself (predicted with the
tracker's poses and sparse points), not in where it was fused. Also reported: the pose error
at fusion per keyframe (position, rotation) after the alignment.

Writes ``NAME.json`` and ``NAME.md`` into ``--out`` (default ``benchmarks/results``); the
re-fused run folders go to ``--work``.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

from bench_common import RESULTS, markdown_table, report_markdown, report_meta, write_results

MESH_KEYS = ("precision", "recall", "fscore")


def pose_errors(records, gt_in_run) -> np.ndarray:
    """(K, 2): position (m) and rotation (degrees) of each keyframe's pose against the truth's."""
    from smapkit.core.geometry import rotation_angle_deg

    out = []
    for r in records:
        E = np.linalg.inv(gt_in_run(r)) @ r.world_T_cam
        out.append((np.linalg.norm(E[:3, 3]), float(rotation_angle_deg(E[:3, :3]))))
    return np.array(out, np.float64).reshape(-1, 2)


def fuse_again(run: Path, work: Path) -> dict:
    """The row of ``run``: pose errors at fusion, and mesh P / R / F fused again at its own and the true poses."""
    from omegaconf import OmegaConf

    from smapkit.evaluation.trajectory import align_trajectories
    from smapkit.io.depth import read_keyframes
    from smapkit.io.ply import write_mesh_ply
    from smapkit.io.trajectory import read_tum_trajectory
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_stage, evaluate_run_dir

    cfg = compose_config(list(OmegaConf.load(run / ".hydra" / "overrides.yaml")))
    records = read_keyframes(run / "keyframes")
    ts, est = read_tum_trajectory(run / "trajectory.txt")
    gt_ts, gt = read_tum_trajectory(run / "groundtruth.txt")
    run_T_gt = np.linalg.inv(align_trajectories(ts, est, gt_ts, gt, "se3").matrix)
    gt_of = dict(zip(gt_ts.tolist(), gt))

    def gt_in_run(r):
        return run_T_gt @ gt_of[int(r.timestamp_ns)]

    errors = pose_errors(records, gt_in_run)
    row = {"run": str(run), "keyframes": len(records),
           "position_error_m": {"median": float(np.median(errors[:, 0])), "p90": float(np.percentile(errors[:, 0], 90))},
           "rotation_error_deg": {"median": float(np.median(errors[:, 1])), "p90": float(np.percentile(errors[:, 1], 90))}}
    for name, pose_of in (("own_poses", lambda r: r.world_T_cam), ("true_poses", gt_in_run)):
        _, fuser = build_stage(cfg, "fuser")
        for r in records:
            fuser.integrate(r.depth, np.full((*r.depth.shape, 3), 128, np.uint8), r.camera, pose_of(r))
        folder = work / f"{run.parent.name}_{run.name}_{name}"
        shutil.rmtree(folder, ignore_errors=True)
        shutil.copytree(run, folder, ignore=lambda p, names: [n for n in names if p == str(run)
                                                              and n.endswith((".glb", ".obj", ".png", ".rrd"))])
        write_mesh_ply(folder / "mesh.ply", fuser.extract_mesh())
        mesh = evaluate_run_dir(folder)["mesh"]
        row[name] = {k: round(float(mesh[k]), 4) for k in MESH_KEYS}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run folders with groundtruth.txt")
    ap.add_argument("--work", type=Path, default=None, help="re-fused run folders (default: a temporary folder)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--name", default="pose_gap")
    ap.add_argument("--note", default="")
    args = ap.parse_args()
    meta = report_meta(args.note)
    work = args.work or Path(tempfile.mkdtemp(prefix="smapkit_pose_gap_"))
    rows = [fuse_again(run, work) for run in args.runs]
    table = markdown_table(
        ["run", "keyframes", "position error median / p90 (m)", "rotation error median / p90 (deg)",
         "own poses P / R / F", "true poses P / R / F"],
        [[r["run"], r["keyframes"],
          f"{r['position_error_m']['median']:.4f} / {r['position_error_m']['p90']:.4f}",
          f"{r['rotation_error_deg']['median']:.3f} / {r['rotation_error_deg']['p90']:.3f}",
          " / ".join(str(r["own_poses"][k]) for k in MESH_KEYS), " / ".join(str(r["true_poses"][k]) for k in MESH_KEYS)]
         for r in rows])
    how = ("Each run's keyframe depth fused again with its fuser (grey, weight 1) at its own poses and at the "
           "ground-truth poses carried into its frame by its SE3 trajectory alignment; both scored like the run.")
    write_results(args.out, args.name, {**meta, "rows": rows},
                  report_markdown("Pose error at fusion against the mesh", meta, how, table, args.note))
    print("\n".join(table))


if __name__ == "__main__":
    main()
