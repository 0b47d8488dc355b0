"""PLY meshes and point clouds.

Format written: binary little-endian PLY, float32 ``x y z``, uchar ``red green blue`` (when
the mesh has colours), faces as ``uchar`` count + ``int`` indices, atomically
(:mod:`smapkit.io.atomic`).

Meshes and point clouds are read (PLY only) through Open3D; whatever Open3D prints while
reading (a truncated file) becomes a :class:`smapkit.core.errors.DataError`, as it would
otherwise return uninitialised values. Output printed by other threads during that short
read is taken for Open3D's: read meshes outside the running pipeline.
"""
from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

from smapkit.core.errors import DataError
from smapkit.core.types import Mesh
from smapkit.io.atomic import atomic_write_bytes


def write_mesh_ply(path: str | Path, mesh: Mesh) -> None:
    """Write ``mesh`` as binary little-endian PLY (float32 xyz, uchar rgb, int faces), atomically."""
    v = np.asarray(mesh.vertices, dtype="<f4").reshape(-1, 3)
    tri = np.asarray(mesh.triangles, dtype="<i4").reshape(-1, 3)
    colors = mesh.vertex_colors
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", "comment written by smapkit",
              f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(tri)}", "property list uchar int vertex_indices", "end_header"]
    verts = np.empty(len(v), dtype=fields)
    verts["x"], verts["y"], verts["z"] = v[:, 0], v[:, 1], v[:, 2]
    if colors is not None:
        c = np.clip(np.round(np.asarray(colors, dtype=np.float64).reshape(-1, 3) * 255), 0, 255)
        if len(c) != len(v):
            raise ValueError(f"{len(c)} vertex colours for {len(v)} vertices")
        verts["red"], verts["green"], verts["blue"] = c[:, 0], c[:, 1], c[:, 2]
    faces = np.empty(len(tri), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = tri
    data = ("\n".join(header) + "\n").encode("ascii") + verts.tobytes() + faces.tobytes()
    atomic_write_bytes(path, data)


def _ply_element_counts(path: Path, what: str) -> dict[str, int]:
    """Element counts declared in a PLY header (``{"vertex": N, "face": M}``)."""
    if not path.is_file():
        raise DataError(path, f"{what} file not found")
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            raise DataError(path, "not a PLY file (it does not start with 'ply')")
        for line_no, raw in enumerate(f, start=2):
            parts = raw.split()
            if parts == [b"end_header"]:
                return counts
            if parts[:1] == [b"element"]:
                try:
                    counts[parts[1].decode()] = int(parts[2])
                except (IndexError, ValueError, UnicodeDecodeError):
                    raise DataError(path, "malformed 'element' line in the PLY header",
                                    line=line_no) from None
            if line_no > 10_000:
                break
    raise DataError(path, "PLY header has no 'end_header' line")


@contextlib.contextmanager
def _capture_c_output():
    """Collect what C code (Open3D and its RPly) prints on file descriptors 1 and 2; the
    text lands in ``box[0]`` when the block ends."""
    box: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        try:
            yield box
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            text = re.sub(r"\x1b\[[0-9;]*m", "", tmp.read().decode(errors="replace"))
            lines = [ln.strip() for ln in text.splitlines() if ln.strip()
                     and "appears to be a geometry::PointCloud" not in ln]  # a valid point file
            box.append(" ".join(lines))


def _read_o3d(path: Path, what: str, reader):
    """Run an Open3D reader; any warning it prints (RPly errors, "Read PLY failed") means the
    file was not read completely, and Open3D may then hand back uninitialised values."""
    from smapkit.core.o3d import open3d

    o3d = open3d()
    counts = _ply_element_counts(path, what)
    with _capture_c_output() as box:
        geometry = reader(o3d, str(path))
    if box[0]:
        raise DataError(path, f"corrupt or truncated PLY: {box[0]}")
    return geometry, counts


def read_mesh_ply(path: str | Path) -> Mesh:
    """Read a PLY triangle mesh -> Mesh (colours in [0, 1] or None).

    A file with vertices but no faces gives a Mesh without triangles. Raises DataError for
    a file that is not PLY, or holds fewer vertices or faces than its header declares.
    """
    path = Path(path)
    m, counts = _read_o3d(path, "mesh", lambda o3d, p: o3d.io.read_triangle_mesh(p))
    vertices = np.asarray(m.vertices, dtype=np.float64)
    triangles = np.asarray(m.triangles, dtype=np.int64)
    n_v, n_f = counts.get("vertex", 0), counts.get("face", 0)
    if len(vertices) == 0 or len(vertices) != n_v or len(triangles) < n_f:
        raise DataError(path, f"read {len(vertices)} of {n_v} vertices and {len(triangles)} of "
                              f"{n_f} faces (truncated or corrupt PLY)")
    colors = np.asarray(m.vertex_colors, dtype=np.float64) if m.has_vertex_colors() else None
    return Mesh(vertices, triangles, colors)


def read_points_ply(path: str | Path) -> np.ndarray:
    """Read the vertices of a PLY point cloud or mesh -> (N, 3) float64."""
    path = Path(path)
    pc, counts = _read_o3d(path, "point", lambda o3d, p: o3d.io.read_point_cloud(p))
    pts = np.asarray(pc.points, dtype=np.float64)
    n_v = counts.get("vertex", 0)
    if len(pts) == 0 or len(pts) != n_v:
        raise DataError(path, f"read {len(pts)} of {n_v} vertices (truncated or corrupt PLY)")
    return pts
