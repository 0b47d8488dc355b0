"""``python -m smapkit.evaluate``: score outputs against ground truth files.

Run mode: ``python -m smapkit.evaluate RUN_DIR`` scores a smapkit run directory again,
rebuilding its dataset's ground truth from the run's ``.hydra/overrides.yaml``.

File modes (combine freely; each adds its group to the table and ``--out``):

    --trajectory EST --gt-trajectory GT [--align se3|sim3|none] [--rpe-delta 1]
    --mesh M.ply (--gt-points P.ply | --gt-mesh G.ply) [--threshold 0.05] [--samples N]
    --depth-dir KEYFRAMES_DIR --gt-depth-dir DIR [--max-depth 3]

Trajectories are TUM text files or EuRoC ASL csv. Ground-truth depth PNGs are 16-bit
millimetres named ``<timestamp_ns>.png`` like the keyframes' ``depth/``. When both a
trajectory and a mesh are given the mesh is moved by the trajectory alignment first.
Bad input ends with one line on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from smapkit.core.errors import DataError, SmapkitError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage dump
        raise SmapkitError(f"{message} (see --help)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m smapkit.evaluate", description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", nargs="?", type=Path, help="a smapkit run directory to score again")
    t = p.add_argument_group("trajectory")
    t.add_argument("--trajectory", type=Path, help="estimated trajectory (TUM or EuRoC csv)")
    t.add_argument("--gt-trajectory", type=Path, help="ground-truth trajectory (TUM or EuRoC csv)")
    t.add_argument("--align", choices=["se3", "sim3", "none"], default="se3",
                   help="Umeyama alignment of the estimate (sim3 for monocular systems)")
    t.add_argument("--max-diff", type=float, default=0.01, help="timestamp tolerance, seconds")
    t.add_argument("--rpe-delta", type=int, default=1, help="RPE frame distance")
    m = p.add_argument_group("mesh")
    m.add_argument("--mesh", type=Path, help="predicted mesh (.ply)")
    m.add_argument("--gt-points", type=Path, help="ground-truth points (.ply vertices)")
    m.add_argument("--gt-mesh", type=Path, help="ground-truth mesh, sampled like the prediction")
    m.add_argument("--threshold", type=float, default=0.05, help="precision/recall distance, m")
    m.add_argument("--max-dist", type=float, default=1.0, help="distance cap, m")
    m.add_argument("--samples", type=int, default=800_000, help="points sampled per mesh")
    m.add_argument("--cull-keyframes", type=Path,
                   help="keyframes folder whose poses (in the GT frame) and camera cull the GT points")
    m.add_argument("--seed", type=int, default=0)
    d = p.add_argument_group("depth")
    d.add_argument("--depth-dir", type=Path, help="a run's keyframes/ folder")
    d.add_argument("--gt-depth-dir", type=Path, help="ground-truth depth PNGs <timestamp_ns>.png, mm")
    d.add_argument("--max-depth", type=float, default=None, help="depth cap, m (EuRoC protocol: 3)")
    p.add_argument("--out", type=Path, help="write the metrics here (metrics.json)")
    return p


def _need(path: Path | None, flag: str) -> Path:
    if path is None:
        raise SmapkitError(f"{flag} is required with this mode")
    if not path.exists():
        raise DataError(path, f"{flag}: no such file or folder")
    return path


def _read_gt_depth_dir(folder: Path, timestamps) -> dict:
    from smapkit.io.depth import read_depth_png

    if not folder.is_dir():
        raise DataError(folder, "--gt-depth-dir: not a folder")
    out = {}
    for ts in timestamps:
        f = folder / f"{int(ts)}.png"
        if f.is_file():
            out[int(ts)] = read_depth_png(f)
    if not out:
        raise DataError(folder, "no ground-truth depth named <timestamp_ns>.png matches a keyframe")
    return out


def evaluate_files(args: argparse.Namespace) -> dict:
    """Load the files named by ``args`` and score them with :func:`score_run`."""
    import numpy as np

    from smapkit.io.depth import read_keyframes
    from smapkit.io.ply import read_mesh_ply, read_points_ply
    from smapkit.io.trajectory import read_trajectory
    from smapkit.evaluation.mesh import sample_mesh_points
    from smapkit.evaluation.score import GroundTruth, score_run

    if not (args.trajectory or args.gt_trajectory or args.mesh or args.depth_dir):
        raise SmapkitError("nothing to evaluate: give --trajectory/--gt-trajectory, --mesh with "
                           "--gt-points or --gt-mesh, or --depth-dir with --gt-depth-dir")
    gt = GroundTruth(max_depth=args.max_depth)
    est_traj = keyframes = mesh = None
    if args.trajectory or args.gt_trajectory:
        est_traj = read_trajectory(_need(args.trajectory, "--trajectory"))
        gt.trajectory = read_trajectory(_need(args.gt_trajectory, "--gt-trajectory"))
    if args.depth_dir or args.gt_depth_dir:
        keyframes = read_keyframes(_need(args.depth_dir, "--depth-dir"))
        gt.depth_by_ts = _read_gt_depth_dir(_need(args.gt_depth_dir, "--gt-depth-dir"),
                                            [k.timestamp_ns for k in keyframes])
    if args.mesh or args.gt_points or args.gt_mesh:
        mesh = read_mesh_ply(_need(args.mesh, "--mesh"))
        if len(mesh.triangles) == 0:
            raise DataError(args.mesh, "the mesh has no faces to sample")
        if (args.gt_points is None) == (args.gt_mesh is None):
            raise SmapkitError("give exactly one of --gt-points and --gt-mesh with --mesh")
        if args.gt_points is not None:
            gt.points = read_points_ply(_need(args.gt_points, "--gt-points"))
        else:
            gt_mesh = read_mesh_ply(_need(args.gt_mesh, "--gt-mesh"))
            if len(gt_mesh.triangles) == 0:
                raise DataError(args.gt_mesh, "the ground-truth mesh has no faces to sample")
            gt.points = sample_mesh_points(gt_mesh, args.samples, np.random.default_rng(args.seed + 1))
        if args.cull_keyframes is not None:
            cull = read_keyframes(_need(args.cull_keyframes, "--cull-keyframes"))
            gt.cameras = cull[0].camera
            gt.camera_poses = np.stack([k.world_T_cam for k in cull])
    if args.samples < 1 or args.threshold <= 0 or args.max_dist <= 0:
        raise SmapkitError("--samples, --threshold and --max-dist must be positive")
    try:
        return score_run(est_traj, keyframes, mesh, gt, align=args.align, max_diff_s=args.max_diff,
                         rpe_delta=args.rpe_delta, mesh_samples=args.samples,
                         threshold=args.threshold, max_dist=args.max_dist, seed=args.seed)
    except ValueError as e:  # nothing left to score (e.g. every GT point culled)
        raise SmapkitError(str(e)) from None


def format_table(metrics: dict) -> str:
    """Metrics groups as an aligned two-column text table."""
    lines = []
    for group, values in metrics.items():
        if not isinstance(values, dict):
            lines.append(f"{group:<28} {values}")
            continue
        lines.append(f"[{group}]")
        for k, v in values.items():
            text = f"{v:.6g}" if isinstance(v, float) else str(v)
            lines.append(f"  {k:<26} {text}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.run_dir is not None:
            from smapkit.mapping.runner import evaluate_run_dir

            metrics = evaluate_run_dir(args.run_dir)
        else:
            metrics = evaluate_files(args)
        if not metrics:
            raise SmapkitError("no metric could be computed from the given files")
        print(format_table(metrics))
        if args.out is not None:
            from smapkit.io.metrics import write_metrics_json

            write_metrics_json(args.out, metrics)
    except (SmapkitError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
