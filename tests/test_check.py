"""python -m smapkit.check on good and broken recordings made from a synthetic sequence."""
import re
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from smapkit.check import main
from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    ds = SyntheticDataset(SyntheticConfig(width=128, height=96, duration_s=2,
                                          cache_dir=str(tmp_path_factory.getbasetemp() / "cache")))
    return ds


def run_check(capsys, *args):
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out + out.err


def test_a_good_euroc_sequence_passes(sequence, capsys):
    code, text = run_check(capsys, "dataset=euroc", f"dataset.path={sequence.mav0.parent}")
    assert code == 0, text
    assert "FAIL" not in text and "summary: 0 failure(s)" in text
    assert re.search(r"40 frames over [12]\.\d s at 20\.0 Hz", text)
    assert "camera-to-world" in text and "(gravity)" in text and "40/40 frames have a ground-truth pose" in text


def test_a_checked_euroc_folder_maps(sequence, tmp_path):
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import run

    cfg = compose_config(["dataset=euroc", f"dataset.path={sequence.mav0.parent}", "tracker=groundtruth",
                          "mvs=planesweep", "mvs.width=64",
                          "mvs.height=48", "mvs.num_planes=16", "mvs.max_sources=3", "evaluation.mesh_samples=5000",
                          "pipeline.max_frames=20"])
    metrics = run(cfg, tmp_path / "run")
    assert metrics["dataset"] == "euroc" and metrics["frames"] == 20 and metrics["mapped_keyframes"] > 0
    # measured F 0.185 on this sequence (20 frames, 16 planes at 64 x 48); limit 0.14
    assert (tmp_path / "run" / "mesh.glb").is_file() and metrics["mesh"]["fscore"] > 0.14, metrics["mesh"]


def test_imu_in_g_is_a_failure_with_its_fix(sequence, tmp_path, capsys):
    root = tmp_path / "seq"
    shutil.copytree(sequence.mav0.parent, root)
    csv = root / "mav0" / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        f = line.split(",")
        out.append(",".join(f[:4] + [repr(float(v) / 9.81) for v in f[4:7]]))
    csv.write_text("\n".join(out) + "\n")
    code, text = run_check(capsys, "dataset=euroc", f"dataset.path={root}")
    assert code == 1
    assert "the accelerometer is in g" in text and "multiply the accelerations by 9.81" in text


def write_folder(root, frames, invert=False):
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    rows = []
    for f in frames:
        cv2.imwrite(str(root / "images" / f"{f.index:04d}.png"), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"{f.index:04d}.png"), np.round(f.gt_depth * 1000).astype(np.uint16))
        pose = np.linalg.inv(f.gt_world_T_cam) if invert else f.gt_world_T_cam
        rows.append(" ".join(repr(float(v)) for v in pose.reshape(-1)))
    (root / "poses.txt").write_text("\n".join(rows) + "\n")
    np.savetxt(root / "K.txt", frames[0].camera.K)


def test_world_to_camera_poses_are_named_and_fixed(sequence, tmp_path, capsys):
    frames = list(sequence)[:24]
    write_folder(tmp_path / "good", frames)
    write_folder(tmp_path / "bad", frames, invert=True)
    code, text = run_check(capsys, "dataset=folder", f"dataset.path={tmp_path / 'good'}", "dataset.fps=20")
    assert code == 0 and "camera-to-world" in text, text
    code, text = run_check(capsys, "dataset=folder", f"dataset.path={tmp_path / 'bad'}", "dataset.fps=20",
                           "dataset.check_poses=false")
    assert code == 1 and "the poses look world-to-camera" in text and "pose_convention=world_to_camera" in text
    code, text = run_check(capsys, "dataset=folder", f"dataset.path={tmp_path / 'bad'}", "dataset.fps=20",
                           "dataset.pose_convention=world_to_camera")
    assert code == 0, text


def test_a_frame_rate_far_above_the_recording_s_is_flagged(sequence, tmp_path, capsys):
    write_folder(tmp_path / "f", list(sequence)[:24])
    code, text = run_check(capsys, "dataset=folder", f"dataset.path={tmp_path / 'f'}", "dataset.fps=20")
    assert code == 0 and re.search(r"OK\s+motion", text), text
    code, text = run_check(capsys, "dataset=folder", f"dataset.path={tmp_path / 'f'}", "dataset.fps=400")
    assert code == 0 and re.search(r"WARN\s+motion .* fast for a hand-held", text), text


def test_missing_folder_and_bad_command_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "smapkit.check", "dataset=euroc", f"dataset.path={tmp_path / 'none'}"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 1
    assert "FAIL  layout" in out.stdout and str(tmp_path / "none") in out.stdout
    out = subprocess.run([sys.executable, "-m", "smapkit.check", f"dataset.path={tmp_path}"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "name the loader" in out.stderr


def test_loader_errors_point_to_the_check(tmp_path):
    out = subprocess.run([sys.executable, "-m", "smapkit", "dataset=euroc", f"dataset.path={tmp_path / 'none'}",
                          f"hydra.run.dir={tmp_path / 'run'}"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    last = out.stderr.strip().splitlines()[-1]
    assert f"python -m smapkit.check dataset=euroc dataset.path={tmp_path / 'none'}" in last


def test_real_recordings_pass(shared_data, capsys):
    """The real excerpts in ../shared/data: HoloLens (depth + camera-to-world poses) and EuRoC V1_01."""
    code, text = run_check(capsys, "dataset=folder", f"dataset.path={shared_data / 'hololens_office'}")
    assert code == 0, text
    assert "camera-to-world: neighbouring depth maps agree" in text and "150/150 frames" in text
    # its frames are ~10 Hz apart: at the folder's default 30 fps the walk is implausibly fast
    assert re.search(r"WARN\s+motion .* 2\.26 m/s", text) and "dataset.fps=" in text
    code, text = run_check(capsys, "dataset=folder", f"dataset.path={shared_data / 'hololens_office'}", "dataset.fps=10")
    assert code == 0 and re.search(r"OK\s+motion .* 0\.75 m/s", text), text
    code, text = run_check(capsys, "dataset=euroc", f"dataset.path={shared_data / 'euroc_v101_micro'}",
                           "dataset.groundtruth_file=V101_cam0_groundtruth.txt")
    assert code == 0, text
    assert "752x480 gray uint8" in text and "at 200 Hz" in text and "(gravity)" in text
