"""Ecosystem costs: exports, the rerun recording, ROS bag reading, smapkit.check, wheel install.

    python benchmarks/ecosystem.py            # 512x384 synthetic frames, wheel install included
    python benchmarks/ecosystem.py --quick    # 128x96, no wheel

Writes ``benchmarks/results/ecosystem[_quick].{json,md}`` with the command, date, commit and
machine. What is timed:

- exports of a mesh fused (Open3D TSDF) from the sequence's ground-truth depth: OBJ, GLB, PLY,
  ``mesh.png`` (CPU ray casting), ``trajectory.png`` (matplotlib)
- the rerun viewer: logging cost per frame (image every frame, pose) and per mesh, and the
  recording's size
- ``dataset=rosbag``: writing a ROS 1 bag of the frames (gray, IMU, poses), indexing it
  (build) and iterating it (decode + undistort)
- ``python -m smapkit.check`` on the sequence folder (in process)
- building the wheel and installing it into a fresh virtual environment (full mode)
"""
from __future__ import annotations

import argparse
import datetime
import json
import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def bench_exports(frames, fuser, work: Path) -> dict:
    from smapkit.mapping import export

    for f in frames[::4]:
        fuser.integrate(f.gt_depth, f.image, f.camera, f.gt_world_T_cam)
    mesh = fuser.extract_mesh()
    out = {"mesh_vertices": int(len(mesh.vertices)), "mesh_triangles": int(len(mesh.triangles))}
    for name in ("obj", "glb", "ply"):
        _, seconds = _timed(export.write_mesh, work / f"mesh.{name}", mesh)
        out[f"{name}_s"] = round(seconds, 3)
        out[f"{name}_mb"] = round((work / f"mesh.{name}").stat().st_size / 1e6, 2)
    _, out["mesh_png_s"] = _timed(export.render_mesh_png, work / "mesh.png", mesh)
    ts = np.array([f.timestamp_ns for f in frames], np.int64)
    poses = np.stack([f.gt_world_T_cam for f in frames])
    _, out["trajectory_png_s"] = _timed(export.plot_trajectory_png, work / "trajectory.png", (ts, poses), (ts, poses))
    out["mesh_png_s"] = round(out["mesh_png_s"], 3)
    out["trajectory_png_s"] = round(out["trajectory_png_s"], 3)
    return out, mesh


def bench_viewer(frames, dataset, mesh, work: Path) -> dict:
    from smapkit.core.types import TrackingResult
    from smapkit.mapping.viewer import RerunViewer, ViewerOptions

    viewer = RerunViewer(ViewerOptions(name="rerun", image_every=1), work, dataset)
    t0 = time.perf_counter()
    for f in frames:
        viewer.on_frame(f)
        viewer.on_tracked(TrackingResult(f.index, f.timestamp_ns, f.gt_world_T_cam))
    per_frame = (time.perf_counter() - t0) / len(frames)
    _, mesh_s = _timed(viewer.on_mesh, mesh)
    _, close_s = _timed(viewer.close)
    size = (work / "recording.rrd").stat().st_size
    return {"log_ms_per_frame": round(per_frame * 1e3, 2), "log_mesh_s": round(mesh_s, 3),
            "flush_s": round(close_s, 3), "rrd_mb_with_one_mesh": round(size / 1e6, 2)}


def bench_rosbag(frames, calibration: Path, work: Path) -> dict:
    import cv2

    from smapkit.datasets.rosbag import RosbagConfig, RosbagDataset
    from smapkit.datasets.rosbag_write import write_bag
    from smapkit.core.types import Frame

    gray = [Frame(f.index, f.timestamp_ns, cv2.cvtColor(f.image, cv2.COLOR_RGB2GRAY), f.camera, f.imu,
                  f.gt_world_T_cam) for f in frames]
    bag = work / "seq.bag"
    _, write_s = _timed(write_bag, bag, gray)
    ds, build_s = _timed(RosbagDataset, RosbagConfig(path=str(bag), calibration=str(calibration),
                                                     groundtruth_topic="/gt/pose", groundtruth_is_camera=True))
    got, iter_s = _timed(lambda: sum(1 for _ in ds))
    return {"frames": len(frames), "bag_mb": round(bag.stat().st_size / 1e6, 2), "write_s": round(write_s, 3),
            "index_s": round(build_s, 3), "iterate_s": round(iter_s, 3),
            "frames_per_s": round(got / iter_s, 1), "imu_samples": int(len(ds.imu))}


def bench_check(dataset_root: Path) -> dict:
    from smapkit.datasets.checks import check_dataset
    from smapkit.datasets.euroc import EurocConfig, EurocDataset

    ds, build_s = _timed(EurocDataset, EurocConfig(path=str(dataset_root)))
    report, check_s = _timed(check_dataset, ds)
    return {"build_s": round(build_s, 3), "check_s": round(check_s, 3), "failures": report.failures,
            "warnings": report.warnings}


def bench_wheel(work: Path) -> dict:
    _, wheel_s = _timed(subprocess.run, [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                                         "--no-build-isolation", "-w", str(work / "dist"), str(ROOT)], check=True,
                        capture_output=True)
    wheel = next((work / "dist").glob("smapkit-*.whl"))
    env_dir = work / "venv"
    _, venv_s = _timed(venv.EnvBuilder(system_site_packages=True, with_pip=False).create, env_dir)
    python = env_dir / "bin" / "python"
    _, install_s = _timed(subprocess.run, [sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                                           "--no-deps", "--ignore-installed", str(wheel)], check=True,
                          capture_output=True)
    _, plugins_s = _timed(subprocess.run, [str(python), "-m", "smapkit", "--plugins"], check=True,
                          capture_output=True, cwd=work)
    return {"wheel_kb": round(wheel.stat().st_size / 1e3, 1), "build_s": round(wheel_s, 2),
            "venv_s": round(venv_s, 2), "install_s": round(install_s, 2), "first_plugins_listing_s": round(plugins_s, 2)}


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [f"# Ecosystem costs ({'quick' if result['quick'] else 'full'})", "",
             f"Command: `{result['command']}`  ", f"Date: {result['date']}, commit {result['commit']}  ",
             f"Machine: {m['cpus']} CPUs, {m['platform']}, Python {m['python']}; 1-minute load average at the "
             f"end: {m['load_average_1min_at_end']} (other jobs slow the numbers).", "",
             f"Frames: {result['frames']} at {result['size']}.", ""]
    for section, values in result["results"].items():
        lines += [f"## {section}", "", "| measure | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in values.items() if v is not None]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="128x96 frames, no wheel install")
    p.add_argument("--seconds", type=float, default=3.0, help="length of the synthetic sequence")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset
    from smapkit.core.registry import default_registry

    width, height = (128, 96) if a.quick else (512, 384)
    dataset = SyntheticDataset(SyntheticConfig(width=width, height=height, duration_s=a.seconds))
    frames = list(dataset)
    fuser_spec = default_registry().get("fuser", "open3d")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        results["exports"], mesh = bench_exports(frames, default_registry().build("fuser", "open3d",
                                                                                   fuser_spec.config()), work)
        results["rerun viewer"] = bench_viewer(frames, dataset, mesh, work)
        results["rosbag"] = bench_rosbag(frames, dataset.mav0 / "cam0" / "sensor.yaml", work)
        results["check"] = bench_check(dataset.mav0.parent)
        if not a.quick:
            results["wheel"] = bench_wheel(work)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip() or "unknown"
    result = {"benchmark": "ecosystem", "quick": a.quick, "command": " ".join(["python", *sys.argv]),
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "commit": commit, "frames": len(frames), "size": f"{width}x{height}",
              "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                          "load_average_1min_at_end": round(os.getloadavg()[0], 2)},
              "results": results}
    name = "ecosystem_quick" if a.quick else "ecosystem"
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
    (a.out / f"{name}.md").write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
