"""BlockGrid: the growing block hash on torch."""
import pytest
import torch

from smapkit_plugins.fusers.torch_tsdf.hashing import BlockGrid, decode_blocks, encode_blocks


def test_keys_round_trip_and_keep_order():
    coords = torch.tensor([[0, 0, 0], [-5, 3, 7], [100, -200, 300], [-16383, 16383, -1]])
    assert torch.equal(decode_blocks(encode_blocks(coords)), coords)
    keys = encode_blocks(torch.tensor([[0, 0, 1], [0, 1, 0], [1, 0, 0]]))
    assert keys[0] < keys[1] < keys[2]


def test_allocate_find_and_grow():
    grid = BlockGrid(0.05, capacity=2)
    first = grid.allocate(torch.tensor([[1, 2, 3], [-1, 0, 4]]))
    assert first.tolist() == [0, 1]
    grid.tsdf[1] = -0.5
    again = grid.allocate(torch.tensor([[-1, 0, 4], [7, 7, 7], [0, 0, 0]]))   # one old, two new
    assert again.tolist() == [1, 2, 3] and len(grid) == 4 and grid.capacity >= 4
    assert float(grid.tsdf[1].max()) == -0.5 and float(grid.tsdf[3].min()) == 1.0  # kept / fresh
    assert grid.find(torch.tensor([[7, 7, 7], [9, 9, 9], [1, 2, 3]])).tolist() == [2, -1, 0]
    assert torch.equal(grid.coords[2], torch.tensor([7, 7, 7]))
    assert float(grid.weight[: len(grid)].sum()) == 0.0


def test_state_round_trip():
    grid = BlockGrid(0.05)
    slots = grid.allocate(torch.tensor([[0, 0, 0], [2, 0, -1]]))
    grid.weight[slots] = torch.rand(2, 8, 8, 8)
    other = BlockGrid(0.05)
    other.load_state(**grid.state())
    assert torch.equal(other.weight[:2], grid.weight[:2]) and bool(other.pending[:2].isinf().all())
    with pytest.raises(ValueError, match="do not match"):
        other.load_state(grid.coords, grid.tsdf[:1], grid.weight[:2], grid.color[:2])


def test_block_resolution_is_bounded():
    with pytest.raises(ValueError, match="block_resolution"):
        BlockGrid(0.05, block_resolution=64)
