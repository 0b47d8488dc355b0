"""Results out: the run's mesh, trajectory and depth in common formats, and two pictures.

:func:`write_run_exports` is called once at the end of :func:`smapkit.mapping.runner.run` and writes,
beside the contract outputs (``mesh.ply``, ``trajectory.txt``, ``keyframes/``)::

    mesh.obj, mesh.glb         the mesh (vertex colours kept) for Blender, MeshLab, web viewers
    trajectory_euroc.csv       the frames tracked ok in EuRoC's ASL csv (``#timestamp [ns],p_RS_R_x [m],...``)
    groundtruth.txt            the dataset's ground-truth camera poses (TUM), when it has some
    keyframes/depth/<ts>.npy   each keyframe's MVS depth, HxW float32 metres (0 = invalid),
                               beside the 16-bit millimetre PNG of the same name
    mesh.png                   the mesh rendered offscreen from a fixed viewpoint
    trajectory.png             the estimated trajectory against the ground truth, seen from above

Pictures need no display: the mesh is ray-cast on the CPU with Open3D, the plot is drawn with
matplotlib's Agg backend.
"""
from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np

from smapkit.io.atomic import atomic_write_bytes
from smapkit.io.trajectory import write_tum_trajectory
from smapkit.core.geometry import rotation_to_quat
from smapkit.core.types import Mesh, PinholeCamera

log = logging.getLogger(__name__)

EUROC_HEADER = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"


# --------------------------------------------------------------------------- files

def write_euroc_trajectory(path: str | Path, timestamps_ns, world_T_cam) -> None:
    """EuRoC ASL csv rows ``t[ns],px,py,pz,qw,qx,qy,qz``; ``world_T_cam`` (N, 4, 4)."""
    ts = np.asarray(timestamps_ns, np.int64).reshape(-1)
    poses = np.asarray(world_T_cam, np.float64).reshape(-1, 4, 4)
    if len(ts) != len(poses):
        raise ValueError(f"{len(ts)} timestamps but {len(poses)} poses")
    q = rotation_to_quat(poses[:, :3, :3]) if len(poses) else np.zeros((0, 4))  # x y z w
    rows = [EUROC_HEADER]
    for t, T, (qx, qy, qz, qw) in zip(ts, poses, q):
        rows.append(f"{int(t)}," + ",".join(f"{v:.9f}" for v in (*T[:3, 3], qw, qx, qy, qz)))
    atomic_write_bytes(path, ("\n".join(rows) + "\n").encode())


def mesh_to_trimesh(mesh: Mesh):
    """A ``trimesh.Trimesh`` of ``mesh`` (vertex colours as RGBA uint8), not re-processed."""
    import trimesh

    colors = None
    if mesh.vertex_colors is not None:
        rgb = np.clip(np.round(np.asarray(mesh.vertex_colors, np.float64) * 255), 0, 255).astype(np.uint8)
        colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    return trimesh.Trimesh(vertices=np.asarray(mesh.vertices, np.float64),
                           faces=np.asarray(mesh.triangles, np.int64), vertex_colors=colors,
                           process=False)


def write_mesh(path: str | Path, mesh: Mesh) -> None:
    """Write ``mesh`` in the format of ``path``'s suffix: ``.obj``, ``.glb`` or ``.ply``."""
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in ("obj", "glb", "ply"):
        raise ValueError(f"unsupported mesh format {path.suffix!r} (obj, glb or ply)")
    if suffix == "obj":
        atomic_write_bytes(path, obj_bytes(mesh))
        return
    data = mesh_to_trimesh(mesh).export(file_type=suffix)
    atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode())


def obj_bytes(mesh: Mesh) -> bytes:
    """Wavefront OBJ text: ``v x y z [r g b]`` (colours in [0, 1], the common extension that
    MeshLab, Blender and trimesh read) and 1-based ``f a b c``; formatted in one pass."""
    v = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
    f = np.asarray(mesh.triangles, np.int64).reshape(-1, 3) + 1
    if mesh.vertex_colors is not None:
        rows = np.concatenate([v, np.asarray(mesh.vertex_colors, np.float64).reshape(-1, 3)], axis=1)
        vertex_text = ("v %.6f %.6f %.6f %.4f %.4f %.4f\n" * len(rows)) % tuple(rows.ravel().tolist())
    else:
        vertex_text = ("v %.6f %.6f %.6f\n" * len(v)) % tuple(v.ravel().tolist())
    face_text = ("f %d %d %d\n" * len(f)) % tuple(f.ravel().tolist())
    return ("# written by smapkit\n" + vertex_text + face_text).encode()


def write_depth_npy(path: str | Path, depth: np.ndarray) -> None:
    """HxW float32 metres as ``.npy``."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(depth, np.float32))
    atomic_write_bytes(path, buf.getvalue())


# --------------------------------------------------------------------------- pictures

def _view_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to ``up`` (deterministic)."""
    up = up / np.linalg.norm(up)
    axis = np.eye(3)[int(np.argmin(np.abs(up)))]
    e1 = axis - up * (axis @ up)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def mesh_view(mesh: Mesh, up: np.ndarray, width: int = 640, height: int = 480,
              azimuth_deg: float = 45.0, elevation_deg: float = 40.0) -> tuple[PinholeCamera, np.ndarray]:
    """The fixed viewpoint of :func:`render_mesh_png`: a camera looking at the mesh's centre
    from ``azimuth``/``elevation`` (about ``up``), far enough to see all of it."""
    v = np.asarray(mesh.vertices, np.float64)
    lo, hi = np.percentile(v, 1, axis=0), np.percentile(v, 99, axis=0)
    centre, radius = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    e1, e2 = _view_basis(up)
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    direction = np.cos(el) * (np.cos(az) * e1 + np.sin(az) * e2) + np.sin(el) * up  # centre -> eye
    f = 0.9 * width
    distance = radius * f / (0.5 * min(width, height))  # the bounding sphere fills the height
    eye = centre + distance * direction
    z = (centre - eye) / np.linalg.norm(centre - eye)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image down
    world_T_cam = np.eye(4)
    world_T_cam[:3, :3] = np.stack([x, y, z], axis=1)
    world_T_cam[:3, 3] = eye
    return PinholeCamera(width, height, f, f, (width - 1) / 2, (height - 1) / 2), world_T_cam


def render_mesh_image(mesh: Mesh, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
    """HxWx3 uint8 RGB picture of ``mesh``: vertex colours (grey without) with headlight
    shading, white where no surface is hit. Ray-cast on the CPU (no display needed)."""
    from smapkit.core.o3d import open3d
    from smapkit.core.geometry import pinhole_rays

    o3d = open3d()
    image = np.full((camera.height, camera.width, 3), 255, np.uint8)
    if len(mesh.triangles) == 0:
        return image
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)))
    rays = pinhole_rays(camera, world_T_cam)
    hit = scene.cast_rays(rays)
    ids = hit["primitive_ids"].numpy().astype(np.int64)
    mask = np.isfinite(hit["t_hit"].numpy())
    if not mask.any():
        return image
    tri = np.asarray(mesh.triangles, np.int64)[ids[mask]]
    uv = hit["primitive_uvs"].numpy()[mask]
    weights = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    if mesh.vertex_colors is not None:
        colors = np.einsum("nk,nkc->nc", weights, np.asarray(mesh.vertex_colors, np.float64)[tri])
    else:
        colors = np.full((len(tri), 3), 0.75)
    normals = hit["primitive_normals"].numpy()[mask]
    directions = rays.numpy()[..., 3:][mask]
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    shade = 0.35 + 0.65 * np.abs(np.sum(normals * directions, axis=1))
    image[mask] = np.clip(np.round(colors * shade[:, None] * 255), 0, 255).astype(np.uint8)
    return image


def render_mesh_png(path: str | Path, mesh: Mesh, up: np.ndarray = (0.0, 0.0, 1.0)) -> None:
    """Write ``mesh.png``: :func:`render_mesh_image` from :func:`mesh_view`'s viewpoint."""
    import cv2

    if len(mesh.vertices) == 0:
        image = np.full((480, 640, 3), 255, np.uint8)
    else:
        camera, world_T_cam = mesh_view(mesh, np.asarray(up, np.float64))
        image = render_mesh_image(mesh, camera, world_T_cam)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"PNG encoding failed for {path}")
    atomic_write_bytes(path, buf.tobytes())


def plot_trajectory_png(path: str | Path, estimate: tuple[np.ndarray, np.ndarray],
                        groundtruth: tuple[np.ndarray, np.ndarray] | None = None,
                        up: np.ndarray = (0.0, 0.0, 1.0), align: str = "se3") -> None:
    """Write ``trajectory.png``: camera positions seen from above (the plane orthogonal to
    ``up``), the estimate aligned to the ground truth (``align``) when there is one.

    Args:
        estimate, groundtruth: ``(timestamps_ns (N,), world_T_cam (N, 4, 4))``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from smapkit.core.errors import SmapkitError
    from smapkit.evaluation.trajectory import align_trajectories

    e1, e2 = _view_basis(np.asarray(up, np.float64))
    est_ts, est_poses = estimate
    est_xyz = np.asarray(est_poses, np.float64).reshape(-1, 4, 4)[:, :3, 3]
    fig = Figure(figsize=(6.4, 5.6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    title = "estimate"
    if groundtruth is not None and len(groundtruth[0]):
        gt_xyz = np.asarray(groundtruth[1], np.float64)[:, :3, 3]
        ax.plot(gt_xyz @ e1, gt_xyz @ e2, "-", color="tab:orange", lw=2, label="ground truth")
        try:
            alignment = align_trajectories(est_ts, est_poses, groundtruth[0], groundtruth[1], align=align)
            est_xyz = alignment.apply_points(est_xyz)
            title = f"estimate ({align}-aligned) vs ground truth"
        except SmapkitError as exc:
            title = f"estimate vs ground truth (not aligned: {str(exc)[:60]})"
    if len(est_xyz):
        ax.plot(est_xyz @ e1, est_xyz @ e2, "--", color="tab:blue", lw=1.5, label="estimate")
        ax.plot(*(est_xyz[:1] @ np.stack([e1, e2], 1)).T, "o", color="tab:green", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("m")
    ax.set_ylabel("m")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:   # an empty run has no lines (matplotlib warns on an empty legend)
        ax.legend(loc="best", fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


# --------------------------------------------------------------------------- the run

def write_run_exports(output_dir: str | Path, result, dataset, align: str = "se3") -> list[Path]:
    """Write every export of a finished run (see the module docs); returns the files written.

    Args:
        result: the :class:`smapkit.mapping.results.RunResult`; the trajectory files and
            picture hold its frames tracked ``ok`` (:meth:`RunResult.tracked_trajectory`).
        dataset: the run's dataset (ground truth and gravity direction, when it has them).
        align: how ``trajectory.png`` aligns the estimate, as ``metrics.json`` scores it.
    """
    out = Path(output_dir)
    written: list[Path] = []
    ts, poses = result.tracked_trajectory()
    write_euroc_trajectory(out / "trajectory_euroc.csv", ts, poses)
    written.append(out / "trajectory_euroc.csv")
    gt = dataset.groundtruth_trajectory()
    if gt is not None and len(gt[0]):
        write_tum_trajectory(out / "groundtruth.txt", gt[0], gt[1])
        written.append(out / "groundtruth.txt")
    for mapped in result.mapped:
        path = out / "keyframes" / "depth" / f"{mapped.keyframe.timestamp_ns}.npy"
        write_depth_npy(path, mapped.prediction.depth)
        written.append(path)
    mesh = result.mesh if result.mesh is not None else Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    for name in ("mesh.obj", "mesh.glb"):
        write_mesh(out / name, mesh)
        written.append(out / name)
    gravity = np.asarray(getattr(dataset.rig, "gravity_world", (0.0, 0.0, -9.81)), np.float64)
    up = -gravity if np.linalg.norm(gravity) > 0 else np.array([0.0, 0.0, 1.0])
    render_mesh_png(out / "mesh.png", mesh, up)
    plot_trajectory_png(out / "trajectory.png", (ts, poses), gt, up, align=align)
    written += [out / "mesh.png", out / "trajectory.png"]
    return written
