"""viewer=rerun on a tiny run: recording.rrd with the documented entities, and every export."""
import os
import subprocess
import sys

import numpy as np
import pytest

from smapkit.mapping.config import compose_config
from smapkit.mapping.runner import run


#: a short, small run (2 s, 64x48 plane sweep) of the default system with ground-truth poses
QUICK = ["tracker=groundtruth", "dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "mvs=planesweep", "mvs.width=64",
         "mvs.height=48", "mvs.num_planes=16", "mvs.max_sources=3", "evaluation.mesh_samples=5000",
         "pipeline.mesh_every=2"]


def test_without_the_viewer_extra_one_clear_error(monkeypatch, tmp_path):
    import smapkit.mapping.viewer as viewer
    from smapkit.core.errors import SmapkitError

    monkeypatch.setitem(sys.modules, "rerun", None)  # as if rerun-sdk were not installed
    with pytest.raises(SmapkitError, match=r"pip install 'smapkit\[viewer\]'"):
        viewer.RerunViewer(viewer.ViewerOptions(name="rerun"), tmp_path, None)


@pytest.fixture(scope="module")
def rerun_run(tmp_path_factory):
    import rerun  # noqa: F401  the [test] extra installs rerun-sdk: missing is an error, not a skip
    cache = tmp_path_factory.getbasetemp() / "cache"
    cfg = compose_config([*QUICK, f"dataset.cache_dir={cache}", "viewer=rerun", "viewer.image_every=2"])
    out = tmp_path_factory.mktemp("rerun_run")
    metrics = run(cfg, out)
    return out, metrics


def entity_paths(rrd) -> dict[str, str]:
    """``{entity path: data columns}`` of a recording, from ``rerun rrd print``."""
    env = dict(os.environ, RERUN_ANALYTICS="0")
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(rrd)], capture_output=True,
                         text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    paths: dict[str, str] = {}
    for line in out.stdout.splitlines():
        if line.startswith("Chunk(") and " - /" in line:
            path, _, columns = line.split(" - /", 1)[1].partition(" - data columns: ")
            paths["/" + path] = paths.get("/" + path, "") + columns
    return paths


def test_recording_holds_the_documented_entities(rerun_run):
    out, metrics = rerun_run
    rrd = out / "recording.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 10_000
    paths = entity_paths(rrd)
    expected = {"/world/camera": "Pinhole", "/world/camera/image": "EncodedImage",
                "/world/trajectory/estimate": "LineStrips3D", "/world/trajectory/groundtruth": "LineStrips3D",
                "/world/landmarks": "Points3D", "/world/keyframe/image": "EncodedImage",
                "/world/keyframe/prior": "DepthImage", "/world/keyframe/mvs": "DepthImage",
                "/world/mesh": "Mesh3D"}
    for path, archetype in expected.items():
        assert path in paths, f"{path} missing; recorded: {sorted(paths)}"
        assert archetype in paths[path], (path, paths[path])
    assert "Transform3D" in paths["/world/camera"] and "Transform3D" in paths["/world/keyframe"]


def test_every_run_folder_has_the_exports(rerun_run):
    import cv2
    import trimesh

    out, metrics = rerun_run
    for name in ["mesh.ply", "mesh.obj", "mesh.glb", "trajectory.txt", "trajectory_euroc.csv",
                 "groundtruth.txt", "mesh.png", "trajectory.png", "metrics.json"]:
        assert (out / name).is_file(), name
    glb = trimesh.load(out / "mesh.glb", force="mesh", process=False)
    ply = trimesh.load(out / "mesh.ply", force="mesh", process=False)
    assert len(glb.faces) == len(ply.faces) > 100
    rows = [r for r in (out / "trajectory_euroc.csv").read_text().splitlines() if not r.startswith("#")]
    assert len(rows) == metrics["frames"] and all(len(r.split(",")) == 8 for r in rows)
    pngs = sorted((out / "keyframes" / "depth").glob("*.png"))
    npys = sorted((out / "keyframes" / "depth").glob("*.npy"))
    assert len(pngs) == len(npys) == metrics["mapped_keyframes"] > 0
    depth = np.load(npys[0])
    png = cv2.imread(str(pngs[0]), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and depth.dtype == np.float32 and depth.shape == png.shape
    assert np.abs(depth * 1000 - png)[png > 0].max() <= 0.5 + 1e-3  # the PNG is the rounded npy
    picture = cv2.imread(str(out / "mesh.png"))
    assert (picture < 250).any(axis=2).mean() > 0.05  # the mesh is visible


def test_the_drawn_path_is_the_frames_tracked_ok_with_recovered_ones_in_place(tmp_path):
    """No jump from the origin for the frames before a start; recovered frames join the path."""
    import smapkit.mapping.viewer as viewer
    from smapkit.core.types import TrackingResult
    from smapkit.testing import small_sequence

    _, ds = small_sequence()
    view = viewer.RerunViewer(viewer.ViewerOptions(name="rerun"), tmp_path, ds)

    def pose(x):
        T = np.eye(4)
        T[0, 3] = x
        return T

    for i in range(3):                                   # before the start: identity, not ok
        view.on_tracked(TrackingResult(i, i, np.eye(4), ok=False))
    assert view._estimate == {}
    view.on_tracked(TrackingResult(3, 3, pose(3.0), recovered=tuple(TrackingResult(i, i, pose(float(i)))
                                                                  for i in (1, 2))))
    view.on_tracked(TrackingResult(4, 4, pose(4.0)))
    assert sorted(view._estimate) == [1, 2, 3, 4]
    assert [view._estimate[i][0] for i in sorted(view._estimate)] == [1.0, 2.0, 3.0, 4.0]
