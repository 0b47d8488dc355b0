"""Exports: mesh formats, EuRoC trajectory, depth .npy and the two pictures."""
import cv2
import numpy as np
import pytest

from smapkit.mapping import export
from smapkit.io.trajectory import read_euroc_trajectory, read_tum_trajectory, write_tum_trajectory
from smapkit.core.types import Mesh


def box_mesh(size=1.0, colored=True) -> Mesh:
    """A closed axis-aligned box (8 vertices, 12 triangles) with a colour per vertex."""
    v = np.array([[x, y, z] for x in (0, size) for y in (0, size) for z in (0, size)], np.float64)
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    colors = v / size if colored else None
    return Mesh(v, np.array(faces, np.int64), colors)


def poses_along_x(n=20):
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.linspace(0, 2, n)
    angle = np.linspace(0, 1, n)
    poses[:, 0, 0], poses[:, 0, 1] = np.cos(angle), -np.sin(angle)
    poses[:, 1, 0], poses[:, 1, 1] = np.sin(angle), np.cos(angle)
    return np.arange(n, dtype=np.int64) * 50_000_000 + 1_403_636_579_763_555_584, poses


@pytest.mark.parametrize("fmt", ["obj", "glb", "ply"])
def test_mesh_formats_keep_vertices_faces_and_colours(tmp_path, fmt):
    import trimesh

    mesh = box_mesh()
    export.write_mesh(tmp_path / f"m.{fmt}", mesh)
    back = trimesh.load(tmp_path / f"m.{fmt}", force="mesh", process=False)
    assert len(back.faces) == 12
    assert np.allclose(np.sort(back.vertices, axis=0), np.sort(mesh.vertices, axis=0), atol=1e-6)
    got = {tuple(np.round(v, 4)): tuple(c[:3]) for v, c in zip(back.vertices, back.visual.vertex_colors)}
    for v, c in zip(mesh.vertices, mesh.vertex_colors):  # OBJ: the "v x y z r g b" extension
        assert got[tuple(np.round(v, 4))] == tuple(np.round(c * 255).astype(int))


def test_unknown_mesh_format_is_refused(tmp_path):
    with pytest.raises(ValueError, match="stl"):
        export.write_mesh(tmp_path / "m.stl", box_mesh())


def test_euroc_trajectory_reads_back_as_the_tum_one(tmp_path):
    ts, poses = poses_along_x()
    export.write_euroc_trajectory(tmp_path / "t.csv", ts, poses)
    write_tum_trajectory(tmp_path / "t.txt", ts, poses)
    ts_e, poses_e = read_euroc_trajectory(tmp_path / "t.csv")
    ts_t, poses_t = read_tum_trajectory(tmp_path / "t.txt")
    assert np.array_equal(ts_e, ts) and np.array_equal(ts_t, ts)
    assert np.allclose(poses_e, poses, atol=1e-8) and np.allclose(poses_t, poses_e, atol=1e-8)
    assert (tmp_path / "t.csv").read_text().startswith("#timestamp [ns],p_RS_R_x [m]")


def test_depth_npy_round_trip(tmp_path):
    depth = np.random.default_rng(0).uniform(0.3, 4.0, (12, 16)).astype(np.float32)
    depth[0, 0] = 0
    export.write_depth_npy(tmp_path / "d.npy", depth)
    back = np.load(tmp_path / "d.npy")
    assert back.dtype == np.float32 and np.array_equal(back, depth)


def test_mesh_png_shows_the_mesh_in_its_colours(tmp_path):
    export.render_mesh_png(tmp_path / "mesh.png", box_mesh())
    image = cv2.imread(str(tmp_path / "mesh.png"))
    assert image.shape == (480, 640, 3)
    covered = (image < 250).any(axis=2)
    assert 0.05 < covered.mean() < 0.9           # the box fills part of the view
    ys, xs = np.nonzero(covered)                  # ... around the centre
    assert abs(xs.mean() - 320) < 80 and abs(ys.mean() - 240) < 80
    assert len(np.unique(image[covered].reshape(-1, 3) // 32, axis=0)) > 5  # colours, shaded

    export.render_mesh_png(tmp_path / "grey.png", box_mesh(colored=False))
    grey = cv2.imread(str(tmp_path / "grey.png"))[covered]
    assert np.abs(grey.astype(int) - grey[:, :1]).max() <= 1  # no colours: grey shades


def test_mesh_view_looks_at_the_centre():
    camera, world_T_cam = export.mesh_view(box_mesh(2.0), np.array([0.0, 0.0, 1.0]))
    centre_cam = np.linalg.inv(world_T_cam) @ np.array([1.0, 1.0, 1.0, 1.0])
    assert centre_cam[2] > 0
    assert np.allclose(centre_cam[:2] / centre_cam[2] * camera.fx + [camera.cx, camera.cy],
                       [camera.cx, camera.cy], atol=1e-6)
    assert world_T_cam[2, 3] > 1.0  # above: elevation 40 degrees about +z


def test_trajectory_png_is_written_with_and_without_ground_truth(tmp_path):
    ts, poses = poses_along_x()
    export.plot_trajectory_png(tmp_path / "a.png", (ts, poses))
    shifted = poses.copy()
    shifted[:, :3, 3] += [5.0, 0.0, 0.0]
    export.plot_trajectory_png(tmp_path / "b.png", (ts, shifted), (ts, poses))
    for name in ("a.png", "b.png"):
        image = cv2.imread(str(tmp_path / name))
        assert image is not None and image.shape[0] > 300 and image.shape[1] > 300
        assert (image < 128).any() and (image > 250).mean() > 0.5
