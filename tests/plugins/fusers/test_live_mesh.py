"""live_mesh of both fusers: beside a thread that integrates, only changed blocks re-meshed,
and the cache assembled into exactly the mesh of a full extraction."""
import threading

import numpy as np
import pytest

from smapkit.mapping.policy import canonical_mesh
from smapkit.testing import build, small_sequence


def _frames(step=3):
    frames, _ = small_sequence()
    return [(f.gt_depth.astype(np.float32), f.image, f.camera, f.gt_world_T_cam) for f in frames[::step]]


def _same(a, b):
    for x, y in ((a.vertices, b.vertices), (a.triangles, b.triangles), (a.vertex_colors, b.vertex_colors)):
        np.testing.assert_array_equal(x, y)


def test_torch_tsdf_incremental_extraction_is_exactly_a_full_one():
    fuser = build("fuser", "torch_tsdf")
    for i, frame in enumerate(_frames()):
        fuser.integrate(*frame)
        if i % 3 == 1:
            live = fuser.live_mesh()
            assert live is not None and fuser.live_mesh() is None       # unchanged: nothing to mesh
    assert fuser.mesher.last_remeshed < len(fuser.grid)                 # the last one re-meshed a part
    _same(fuser.extract_mesh(), fuser.mesher.extract(fuser.grid, full=True))  # same arrays, not only canonical


@pytest.mark.parametrize("name", ["torch_tsdf", "open3d"])
def test_live_mesh_beside_integration(name, monkeypatch):
    """A thread integrates every frame while live_mesh runs: the marching cubes of the first
    extraction wait until an integration happened during them (so integrate is not locked out
    by meshing), and the final mesh is that of a fuser fed the same frames alone."""
    from smapkit_plugins.fusers.torch_tsdf import meshing

    frames = _frames()
    fuser, alone = build("fuser", name), build("fuser", name)
    fuser.integrate(*frames[0])
    during = {"waited": None}
    march, marching = meshing.march, threading.Event()

    def slow_march(patch, min_weight=0.0):
        if during["waited"] is None:
            start = fuser.integrated
            during["waited"] = False
            marching.set()
            for _ in range(600):
                if fuser.integrated > start:
                    during["waited"] = True
                    break
                threading.Event().wait(0.05)
        return march(patch, min_weight)

    def integrate_the_rest():   # starts once the first marching cubes run (no race with live_mesh)
        marching.wait(60)
        for f in frames[1:]:
            fuser.integrate(*f)

    monkeypatch.setattr(meshing, "march", slow_march)
    worker = threading.Thread(target=integrate_the_rest)
    worker.start()
    meshes = int(fuser.live_mesh() is not None)    # its marching cubes wait for an integration
    while worker.is_alive():
        meshes += fuser.live_mesh() is not None
    worker.join()
    assert during["waited"] and meshes >= 1 and fuser.integrated == len(frames)
    for f in frames:
        alone.integrate(*f)
    a, b = canonical_mesh(fuser.extract_mesh()), canonical_mesh(alone.extract_mesh())
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert len(a.triangles) == len(b.triangles)
    if name == "torch_tsdf":
        _same(fuser.extract_mesh(), fuser.mesher.extract(fuser.grid, full=True))


def test_open3d_live_mesh_has_open3d_vertices():
    fuser = build("fuser", "open3d")
    for i, frame in enumerate(_frames()):
        fuser.integrate(*frame)
        if i % 4 == 1:
            assert fuser.live_mesh() is not None
    live = fuser.live_mesh()
    assert live is not None and fuser.live_mesh() is None
    mirror = fuser._mirror
    assert len(mirror.grid) == fuser._grid.hashmap().size()          # every block copied, once
    own = canonical_mesh(fuser.extract_mesh())
    welded = canonical_mesh(mirror.mesher.extract(mirror.grid, weld=True))
    np.testing.assert_array_equal(welded.vertices, own.vertices)      # Open3D's vertices exactly
    np.testing.assert_allclose(welded.vertex_colors, own.vertex_colors, atol=1e-6)
    assert len(live.triangles) == len(own.triangles)                  # its own triangulation of each cube
    full = canonical_mesh(mirror.mesher.extract(mirror.grid, full=True, weld=True))
    np.testing.assert_array_equal(full.vertices, welded.vertices)     # incremental = full
    np.testing.assert_array_equal(full.triangles, welded.triangles)


def test_open3d_live_mesh_starts_again_after_load(tmp_path):
    fuser = build("fuser", "open3d")
    assert fuser.live_mesh() is None                                  # nothing fused
    frames = _frames()
    for f in frames[:3]:
        fuser.integrate(*f)
    saved = fuser.save(tmp_path)
    other = build("fuser", "open3d")
    other.integrate(*frames[5])
    other.live_mesh()
    other.load(saved)
    assert len(other.live_mesh().triangles) == len(fuser.live_mesh().triangles)
