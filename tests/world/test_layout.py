import numpy as np

from smapkit.world.layout import Layout, Room, footprint, overlap
from smapkit.world.shapes import Geo, yaw_pose


def test_room_walls_and_occupancy():
    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    room = Room(lo, hi)
    assert room.length == [4.0, 3.0, 4.0, 3.0]
    for k, T in enumerate(room.frames):   # x along the wall, y into the room
        p = (T @ [room.length[k] / 2, 0.5, 0.0, 1.0])[:2]
        assert np.isclose(min(np.min(p - lo[:2]), np.min(hi[:2] - p)), 0.5)
    assert room.wall_free(0, 1.0, 2.0, 0.0, 1.0)
    room.blocks.append((0, 1.0, 2.0, 0.0, 1.0))
    assert not room.wall_free(0, 1.5, 2.5, 0.5, 0.8)      # overlaps the block
    assert room.wall_free(0, 1.5, 2.5, 1.2, 1.5)          # above it
    assert room.wall_free(1, 1.5, 2.5, 0.5, 0.8)          # another wall
    assert not room.wall_free(0, 0.0, 0.5, 0.0, 1.0)      # into the corner

    rect = footprint(yaw_pose(np.pi / 2, (0.5, 0.0, 0.0)), 1.0, 0.4)
    assert np.allclose(rect, (0.3, -0.5, 0.7, 0.5))
    assert room.floor_free(rect, 0.1)
    room.rects.append(rect)
    assert not room.floor_free((0.6, 0.0, 1.0, 0.2), 0.0)    # overlaps it
    assert room.floor_free((0.8, 0.0, 1.0, 0.2), 0.0) and not room.floor_free((0.8, 0.0, 1.0, 0.2), 0.2)
    assert not room.floor_free((1.8, 0.0, 2.2, 0.2), 0.0)    # through the wall
    assert overlap(rect, (0.0, 0.0, 0.4, 0.1)) and not overlap(rect, (0.8, 0.0, 1.0, 0.1))


def test_wall_items_take_their_stretch_and_small_ones_are_no_look_at_targets():
    lay = Layout(np.random.default_rng(0), np.array([4.0, 3.0, 2.5]), 0.0, 1.0)
    g = Geo()
    g.box(0, (0.0, 0.01, 0.2), (0.4, 0.02, 0.4))
    lay.wall_item("picture", 1, 1.0, 1.2, g)                # wall 1: x = 2, running along +y
    lay.wall_item("switch", 1, 2.0, 1.0, g)
    assert [name for name, _, _ in lay.objects] == ["wall:picture"]
    _, blo, bhi = lay.objects[0]
    assert np.allclose(blo, [1.98, -0.7, 1.2]) and np.allclose(bhi, [2.0, -0.3, 1.6])
    assert np.allclose(lay.room.blocks[0][1:], (0.8, 1.2, 1.2, 1.6))
    assert not lay.room.wall_free(1, 1.0, 1.1, 1.3, 1.4) and not lay.room.wall_free(1, 1.9, 2.1, 1.1, 1.2)
    assert sum(len(t) for t in lay.geo.tri) == 24           # both boxes went into the scene's soup
