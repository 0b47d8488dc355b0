"""Marching cubes: the generated table, a closed outward-facing sphere, incremental = full."""
import numpy as np
import torch

from smapkit_plugins.fusers.torch_tsdf.hashing import BlockGrid
from smapkit_plugins.fusers.torch_tsdf.mc_table import triangle_table
from smapkit_plugins.fusers.torch_tsdf.meshing import IncrementalMesher

CENTRE, RADIUS, VOXEL, TRUNC = np.array([0.13, 0.07, -0.05]), 0.3, 0.04, 0.12


def sphere_grid() -> BlockGrid:
    grid = BlockGrid(VOXEL)
    r = torch.arange(-3, 3)
    slots = grid.allocate(torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3))
    local = torch.stack(torch.meshgrid(*(torch.arange(8),) * 3, indexing="ij"), -1)
    centres = (grid.coords[slots][:, None, None, None, :] * 8 + local[None]).double() * VOXEL
    sdf = torch.linalg.norm(centres - torch.tensor(CENTRE), dim=-1) - RADIUS
    grid.tsdf[slots] = (sdf / TRUNC).clamp(-1, 1).float()
    grid.weight[slots] = 1.0
    grid.color[slots] = torch.tensor([0.2, 0.4, 0.6])
    return grid


def test_table_has_the_classic_shape():
    table, counts = triangle_table()
    assert table.shape == (256, 15) and counts.max() == 5
    assert counts[0] == counts[255] == 0 and (counts[1:255] > 0).all()
    # complementary patterns cut the same edges
    for p in (1, 7, 60, 105):
        assert set(table[p][table[p] >= 0]) == set(table[255 - p][table[255 - p] >= 0])


def test_sphere_is_closed_exact_and_faces_outwards():
    mesh = IncrementalMesher().extract(sphere_grid(), weld=True)
    v, tri = mesh.vertices, mesh.triangles
    assert len(tri) > 1000
    assert np.abs(np.linalg.norm(v - CENTRE, axis=1) - RADIUS).max() < 0.02 * VOXEL
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), 1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    assert (uses == 2).all()                                   # closed, blocks stitched
    assert len(v) - len(uses) + len(tri) == 2                  # Euler characteristic of a sphere
    normal = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    assert ((normal * (v[tri].mean(1) - CENTRE)).sum(1) > 0).all()
    assert np.allclose(mesh.vertex_colors, [0.2, 0.4, 0.6], atol=1e-6)
    unwelded = IncrementalMesher().extract(sphere_grid())        # block-face vertices once per block
    assert len(unwelded.triangles) == len(tri) and len(v) < len(unwelded.vertices) < 1.5 * len(v)


def test_unobserved_voxels_are_not_meshed():
    grid = sphere_grid()
    grid.weight[grid.find(torch.tensor([[0, 0, 0]]))] = 0.0
    assert len(IncrementalMesher().extract(grid).triangles) < len(IncrementalMesher().extract(sphere_grid()).triangles)


def _triangle_set(mesh) -> set:
    return {tuple(np.round(np.sort(mesh.vertices[t], axis=0).ravel(), 6)) for t in mesh.triangles}


def test_incremental_extraction_equals_a_full_one():
    grid = sphere_grid()
    mesher = IncrementalMesher()
    mesher.extract(grid)
    slot = grid.find(torch.tensor([[0, 0, 0]]))
    grid.tsdf[slot] = (grid.tsdf[slot] + 0.3).clamp(max=1.0)      # dent one block
    grid.pending[slot] = 0.3
    incremental = mesher.extract(grid)
    assert mesher.last_remeshed <= 8                              # the block and its - neighbours
    full = IncrementalMesher().extract(grid)
    assert _triangle_set(incremental) == _triangle_set(full)
    assert mesher.extract(grid).triangles.shape == full.triangles.shape and mesher.last_remeshed == 0


def test_tolerance_defers_small_changes_until_they_add_up():
    grid = sphere_grid()
    mesher = IncrementalMesher(tolerance=0.01, truncation=TRUNC)   # 0.01 m = 0.083 TSDF units
    mesher.extract(grid)
    slot = grid.find(torch.tensor([[0, 0, 0]]))
    for step in range(2):
        grid.tsdf[slot] = (grid.tsdf[slot] + 0.05).clamp(max=1.0)  # 0.6 cm of surface motion
        grid.pending[slot] += 0.05
        mesher.extract(grid)
        assert mesher.last_remeshed == (0 if step == 0 else 8)    # then 1.2 cm: the block and its - neighbours
    assert float(grid.pending[slot]) == 0.0
    grid.weight[slot, 0, 0, 0] = 0.0                              # a first observation always counts
    grid.pending[slot] = float("inf")
    mesher.extract(grid)
    assert mesher.last_remeshed > 0


def test_fusing_marks_only_blocks_whose_tsdf_moved(box_room):
    from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig, TorchTSDFFuser

    fuser = TorchTSDFFuser(TorchTSDFConfig(voxel_size=0.04, sdf_trunc=0.12))
    pose = box_room.views()[2]
    image, depth = box_room.render(pose)
    fuser.integrate(depth, image, box_room.camera, pose)
    fuser.extract_mesh()
    fuser.integrate(depth, image, box_room.camera, pose)           # the same view again: TSDF unchanged
    assert float(fuser.grid.pending[: len(fuser.grid)].max()) < 1e-6
    assert fuser.extract_mesh() is fuser.extract_mesh()             # cached: nothing to re-mesh
    fuser.mesher.extract(fuser.grid)
    assert fuser.mesher.last_remeshed == 0
