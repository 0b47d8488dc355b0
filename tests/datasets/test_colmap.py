"""COLMAP loader: text and binary models written from a rendered synthetic sequence."""
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.colmap import ColmapConfig, ColmapDataset, read_model
from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset
from smapkit.core.errors import DataError
from smapkit.core.geometry import rotation_to_quat


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    ds = SyntheticDataset(SyntheticConfig(width=128, height=96, duration_s=2,
                                          cache_dir=str(tmp_path_factory.getbasetemp() / "cache")))
    return list(ds)[::2], ds.rig.camera


def colmap_images(frames):
    """(name, qw qx qy qz, t, observed 3D points) per frame: COLMAP's world-to-camera poses."""
    rows = []
    for f in frames:
        cam_T_world = np.linalg.inv(f.gt_world_T_cam)
        qx, qy, qz, qw = rotation_to_quat(cam_T_world[:3, :3])
        v, u = np.mgrid[8:f.gt_depth.shape[0]:24, 8:f.gt_depth.shape[1]:24]
        z = f.gt_depth[v, u]
        cam = f.camera
        pts = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], -1)[z > 0]
        world = pts @ f.gt_world_T_cam[:3, :3].T + f.gt_world_T_cam[:3, 3]
        rows.append((f"{f.index:04d}.png", (qw, qx, qy, qz), cam_T_world[:3, 3], np.stack([u, v], -1)[z > 0], world))
    return rows


def _num(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def write_images(folder: Path, frames) -> None:
    (folder / "images").mkdir(parents=True)
    for f in frames:
        cv2.imwrite(str(folder / "images" / f"{f.index:04d}.png"), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))


def write_text_model(folder: Path, frames, camera, model="PINHOLE", params=None) -> None:
    sparse = folder / "sparse" / "0"
    sparse.mkdir(parents=True)
    params = params or [camera.fx, camera.fy, camera.cx, camera.cy]
    (sparse / "cameras.txt").write_text("# Camera list\n# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                                        f"1 {model} {camera.width} {camera.height} {_num(params)}\n")
    lines, points, pid = ["# Image list with two lines of data per image:"], [], 1
    for i, (name, q, t, uv, world) in enumerate(colmap_images(frames), start=1):
        lines.append(f"{i} {_num(q)} {_num(t)} 1 {name}")
        obs = []
        for (u, v), xyz in zip(uv, world):
            obs.append(f"{u} {v} {pid}")
            points.append(f"{pid} {_num(xyz)} 128 128 128 0.5 {i} {len(obs) - 1}")
            pid += 1
        lines.append(" ".join(obs) if i % 3 else "")  # some images without observations
    (sparse / "images.txt").write_text("\n".join(lines) + "\n")
    (sparse / "points3D.txt").write_text("# 3D point list\n" + "\n".join(points) + "\n")


def write_binary_model(folder: Path, frames, camera) -> None:
    sparse = folder / "sparse" / "0"
    sparse.mkdir(parents=True)
    (sparse / "cameras.bin").write_bytes(struct.pack("<QiiQQ4d", 1, 1, 1, camera.width, camera.height,
                                                     camera.fx, camera.fy, camera.cx, camera.cy))
    data, pts, pid = [struct.pack("<Q", len(frames))], [], 1
    for i, (name, q, t, uv, world) in enumerate(colmap_images(frames), start=1):
        data.append(struct.pack("<i7di", i, *q, *t, 1) + name.encode() + b"\0" + struct.pack("<Q", len(uv)))
        for (u, v), xyz in zip(uv, world):
            data.append(struct.pack("<ddq", u, v, pid))
            pts.append(struct.pack("<Q3d3BdQii", pid, *xyz, 128, 128, 128, 0.5, 1, i, 0))
            pid += 1
    (sparse / "images.bin").write_bytes(b"".join(data))
    (sparse / "points3D.bin").write_bytes(struct.pack("<Q", len(pts)) + b"".join(pts))


@pytest.mark.parametrize("fmt", ["text", "binary"])
def test_poses_are_the_inverted_world_to_camera_ones(sequence, tmp_path, fmt):
    frames, camera = sequence
    write_images(tmp_path, frames)
    (write_text_model if fmt == "text" else write_binary_model)(tmp_path, frames, camera)
    ds = ColmapDataset(ColmapConfig(path=str(tmp_path)))
    assert len(ds) == len(frames) and ds.skipped == {}
    assert ds.rig.camera == camera
    got = list(ds)
    for f, g in zip(frames, got):
        assert np.allclose(g.gt_world_T_cam, f.gt_world_T_cam, atol=1e-9)
        assert np.array_equal(g.image, f.image)
    assert np.allclose(np.diff([g.timestamp_ns for g in got]), 1e9 / 30, atol=1)
    lo, hi = ds.depth_range_m
    assert 0.2 < lo < hi < 8.0


def test_text_and_binary_models_agree(sequence, tmp_path):
    frames, camera = sequence
    write_text_model(tmp_path / "t", frames, camera)
    write_binary_model(tmp_path / "b", frames, camera)
    ct, it, pt = read_model(tmp_path / "t" / "sparse" / "0")
    cb, ib, pb = read_model(tmp_path / "b" / "sparse" / "0")
    assert ct[1].params == pytest.approx(cb[1].params) and len(pt) == len(pb)
    for k in it:
        assert it[k].name == ib[k].name and np.allclose(it[k].world_T_cam, ib[k].world_T_cam)


def test_scale_and_distorted_model(sequence, tmp_path):
    frames, camera = sequence
    write_images(tmp_path, frames)
    write_text_model(tmp_path, frames, camera, "OPENCV",
                     [camera.fx, camera.fy, camera.cx, camera.cy, -0.1, 0.01, 0.0, 0.0])
    ds = ColmapDataset(ColmapConfig(path=str(tmp_path), scale=2.0))
    assert ds.undistorter is not None and ds.rig.camera.distortion == ()
    first = next(iter(ds))
    assert np.allclose(first.gt_world_T_cam[:3, 3], 2.0 * frames[0].gt_world_T_cam[:3, 3])


def test_bad_models_are_one_line_errors(sequence, tmp_path):
    frames, camera = sequence
    write_images(tmp_path, frames)
    with pytest.raises(DataError, match="no COLMAP model"):
        ColmapDataset(ColmapConfig(path=str(tmp_path)))
    write_text_model(tmp_path, frames, camera, "FOV", [camera.fx, camera.fy, camera.cx, camera.cy, 0.9])
    with pytest.raises(DataError, match="FOV is not supported"):
        ColmapDataset(ColmapConfig(path=str(tmp_path)))
    cams = tmp_path / "sparse" / "0" / "cameras.txt"
    cams.write_text("1 PINHOLE 128 96 100 100 64\n")
    with pytest.raises(DataError, match=r"cameras.txt:1: PINHOLE has 4 parameters"):
        ColmapDataset(ColmapConfig(path=str(tmp_path)))


def test_mapping_runs_on_a_colmap_model(sequence, tmp_path):
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import run

    frames, camera = sequence
    write_images(tmp_path / "scene", frames)
    write_text_model(tmp_path / "scene", frames, camera)
    cfg = compose_config(["dataset=colmap", f"dataset.path={tmp_path / 'scene'}", "tracker=groundtruth",
                          "mvs=planesweep", "mvs.width=64", "mvs.height=48", "mvs.num_planes=16", "mvs.max_sources=3"])
    metrics = run(cfg, tmp_path / "run")
    assert metrics["frames"] == len(frames) and metrics["mapped_keyframes"] > 0
    assert (tmp_path / "run" / "mesh.glb").stat().st_size > 1000


def test_check_reports_the_model_scale(sequence, tmp_path, capsys):
    from smapkit.check import main

    frames, camera = sequence
    write_images(tmp_path, frames)
    write_text_model(tmp_path, frames, camera)
    assert main(["dataset=colmap", f"dataset.path={tmp_path}"]) == 0
    text = capsys.readouterr().out
    assert "OK    scale" in text and "camera-to-world" not in text  # no depth: no convention check
    assert main(["dataset=colmap", f"dataset.path={tmp_path}", "dataset.scale=0.01"]) == 0
    text = capsys.readouterr().out
    assert "WARN  scale" in text and "dataset.scale=" in text


def test_a_quaternion_far_from_unit_is_refused(sequence, tmp_path):
    frames, camera = sequence
    write_images(tmp_path, frames)
    write_text_model(tmp_path, frames, camera)
    images = tmp_path / "sparse" / "0" / "images.txt"
    lines = images.read_text().splitlines()
    tokens = lines[5].split()                                   # image 3 (line 6)
    tokens[1:5] = [repr(2 * float(v)) for v in tokens[1:5]]     # |q| = 2
    lines[5] = " ".join(tokens)
    images.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"images.txt:6: .*quaternion"):
        ColmapDataset(ColmapConfig(path=str(tmp_path)))
