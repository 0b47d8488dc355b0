"""Room layout: the room's box, what is already taken on its walls and floor, and the steps
that build the shell, place furniture and floor clutter and hang the ceiling lights.

A :class:`Layout` is the room under construction that every step of
:func:`smapkit.world.scene.generate_scene` adds to: the :class:`Room` (wall frames and
occupancy), the scene's :class:`~smapkit.world.palette.Palette` and random generator, the
triangle soup and the look-at objects. The steps draw from that one generator, so their
order fixes the room a seed gives. Wall items are in :mod:`smapkit.world.walls`.
"""
from __future__ import annotations

import numpy as np

from smapkit.world.furniture import CENTRE_ITEMS, WALL_ITEMS, chair, floor_thing
from smapkit.world.palette import Palette
from smapkit.world.shapes import Geo, yaw_pose


class Room:
    """Walls indexed 0..3: y=min, x=max, y=max, x=min; each has a frame with x along the wall,
    y pointing into the room, z up, origin at the wall's start on the floor."""

    def __init__(self, lo, hi):
        self.lo, self.hi = lo, hi
        X, Y = hi[0] - lo[0], hi[1] - lo[1]
        self.length = [X, Y, X, Y]
        starts = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
        tangents = [(1, 0), (0, 1), (-1, 0), (0, -1)]
        self.frames = []
        for (sx, sy), (tx, ty) in zip(starts, tangents):
            T = np.eye(4)
            T[:3, 0] = (tx, ty, 0)
            T[:3, 1] = (-ty, tx, 0)   # inward normal = z x tangent
            T[:3, 2] = (0, 0, 1)
            T[:3, 3] = (sx, sy, 0)
            self.frames.append(T)
        self.blocks = []   # (wall, s0, s1, z0, z1)
        self.rects = []    # floor rectangles (x0, y0, x1, y1)

    def wall_free(self, wall, s0, s1, z0, z1, pad=0.05):
        if s0 < 0.05 or s1 > self.length[wall] - 0.05:
            return False
        return all(not (w == wall and s0 < b1 + pad and s1 > b0 - pad and z0 < c1 and z1 > c0)
                   for w, b0, b1, c0, c1 in self.blocks)

    def floor_free(self, rect, pad):
        x0, y0, x1, y1 = rect
        if x0 < self.lo[0] - 1e-6 or y0 < self.lo[1] - 1e-6 or x1 > self.hi[0] + 1e-6 or y1 > self.hi[1] + 1e-6:
            return False
        return all(not (x0 < r[2] + pad and x1 > r[0] - pad and y0 < r[3] + pad and y1 > r[1] - pad)
                   for r in self.rects)


def footprint(T, w, d):
    """Axis-aligned floor rectangle (x0, y0, x1, y1) of a ``w`` x ``d`` footprint placed at ``T``."""
    c = np.array([[sx * w / 2, sy * d / 2, 0] for sx in (-1, 1) for sy in (-1, 1)]) @ T[:3, :3].T + T[:3, 3]
    return (c[:, 0].min(), c[:, 1].min(), c[:, 0].max(), c[:, 1].max())


def overlap(a, b) -> bool:
    return a[0] < b[2] and a[2] > b[0] and a[1] < b[3] and a[3] > b[1]


class Layout:
    """A room of ``size`` (x, y, height; floor at z = 0, xy centred on the origin) being built.

    Attributes:
        rng: the scene's generator; pal: its :class:`Palette`; room: the :class:`Room`.
        size: (3,) the room's size; height: ``size[2]``.
        geo: the scene's triangle soup so far; objects: (name, lo, hi) look-at boxes so far.
        low_items: (wall, along-wall centre, width, height) of low furniture against a wall
            (pictures and shelves go above them).
    """

    def __init__(self, rng: np.random.Generator, size: np.ndarray, photo_share: float, clutter: float):
        self.rng, self.size, self.height = rng, size, size[2]
        self.room = Room(np.array([-size[0] / 2, -size[1] / 2, 0.0]), np.array([size[0] / 2, size[1] / 2, size[2]]))
        self.pal = Palette(rng, photo_share)
        self.pal.clutter = clutter
        self.geo = Geo()
        self.objects: list = []
        self.low_items: list = []

    def add_object(self, name: str, g: Geo, T: np.ndarray) -> None:
        """Place furniture ``g`` at ``T``; its bounds become a look-at object."""
        self.geo.extend(g, T)
        lo, hi = g.bounds(T)
        self.objects.append((name, lo, hi))

    def wall_item(self, name: str, k: int, s: float, z: float, g_local: Geo) -> None:
        """Place a local geometry on wall k at along-wall s (its x centre) and height z."""
        T = self.room.frames[k] @ yaw_pose(0, (s, 0, z))
        self.geo.extend(g_local, T)
        lo_, hi_ = g_local.bounds(T)
        if name not in ("switch", "socket"):  # too small to be a look-at target
            self.objects.append(("wall:" + name, lo_, hi_))
        llo, lhi = g_local.bounds()
        self.room.blocks.append((k, s + llo[0], s + lhi[0], z + llo[2], z + lhi[2]))

    def wall_spot(self, width, height, z_range, tries=12):
        """(wall, along-wall centre, bottom z) for a wall item, or None: half the time above a
        low piece of furniture against a wall (pictures over sofas, shelves over desks)."""
        rng, room = self.rng, self.room
        for _try in range(tries):
            if self.low_items and rng.random() < 0.5:
                k, s0, w0, h0 = self.low_items[int(rng.integers(len(self.low_items)))]
                s = s0 + rng.uniform(-0.5, 0.5) * max(w0 - width, 0.0)
                z = h0 + rng.uniform(0.15, 0.45)
                if z + height > self.height - 0.15:
                    continue
            else:
                k = int(rng.integers(4))
                s = rng.uniform(width / 2 + 0.1, max(width / 2 + 0.11, room.length[k] - width / 2 - 0.1))
                z = rng.uniform(*z_range)
            if room.wall_free(k, s - width / 2, s + width / 2, z - 0.05, z + height + 0.05):
                return k, s, z
        return None


def add_shell(lay: Layout) -> int:
    """Floor, ceiling, walls (one may be an accent wall), baseboards; returns the number of
    triangles so far (the shell comes first)."""
    rng, pal, room, geo = lay.rng, lay.pal, lay.room, lay.geo
    size, lo, H = lay.size, room.lo, lay.height
    wall_mat = pal.get("wall", 1)
    accent = int(rng.integers(4)) if rng.random() < 0.5 else -1
    accent_mat = pal.get("accent", 1) if accent >= 0 else wall_mat
    floor_mat, ceil_mat = pal.get("floor", 1), pal.get("ceiling", 1)
    geo.quad(floor_mat, (lo[0], lo[1], 0), (size[0], 0, 0), (0, size[1], 0))
    geo.quad(ceil_mat, (lo[0], lo[1], H), (0, size[1], 0), (size[0], 0, 0))
    base_mat = pal.get("white", 1) if rng.random() < 0.6 else pal.get("wood", 3)
    for k, T in enumerate(room.frames):
        L = room.length[k]
        gw = Geo()
        gw.quad(accent_mat if k == accent else wall_mat, (0, 0, 0), (L, 0, 0), (0, 0, H))
        gw.box(base_mat, (L / 2, 0.008, 0.04), (L, 0.016, 0.08), skip=("-y", "-z"))
        geo.extend(gw, T)
    return sum(len(t) for t in geo.tri)


def add_furniture(lay: Layout, num_objects: int, free_zone_radius: float) -> np.ndarray:
    """Up to ``num_objects`` items: first against the walls, then in the room (tables with
    chairs around them, each chair counting as one), none in a square of half-size
    ``free_zone_radius`` kept free for the camera; returns that square's (2,) centre."""
    rng, room = lay.rng, lay.room
    n_wall = int(round(num_objects * rng.uniform(0.45, 0.65)))
    centre = room.lo[:2] + lay.size[:2] * rng.uniform(0.35, 0.65, 2)
    fz = free_zone_radius
    free_zone = (centre[0] - fz, centre[1] - fz, centre[0] + fz, centre[1] + fz)
    names_w, weights_w = zip(*[(k, v[1]) for k, v in WALL_ITEMS.items()])
    names_c, weights_c = zip(*[(k, v[1]) for k, v in CENTRE_ITEMS.items()])
    pw = np.array(weights_w) / sum(weights_w)
    pc = np.array(weights_c) / sum(weights_c)
    placed = attempts = 0
    while placed < num_objects and attempts < 4 * num_objects:
        attempts += 1
        on_wall = placed < n_wall
        name = str(rng.choice(names_w if on_wall else names_c, p=pw if on_wall else pc))
        builder = (WALL_ITEMS if on_wall else CENTRE_ITEMS)[name][0]
        g, (w, d, h) = builder(lay.pal, rng)
        spot = _against_wall(lay, w, d, h) if on_wall else _in_room(lay, w, d, free_zone)
        if spot is None:
            continue
        T, rect = spot
        room.rects.append(rect)
        lay.add_object(name, g, T)
        placed += 1
        if name == "table" and not on_wall:  # chairs around the table count as objects
            placed = _chairs_around(lay, g, T, placed, num_objects, free_zone)
    return centre


def _against_wall(lay: Layout, w, d, h):
    """(pose, floor rectangle) of a ``w`` x ``d`` x ``h`` item backed against a free stretch of
    wall, the stretch marked taken; None after 25 tries."""
    rng, room = lay.rng, lay.room
    for _try in range(25):
        k = int(rng.integers(4))
        s = rng.uniform(w / 2 + 0.05, room.length[k] - w / 2 - 0.05)
        if not room.wall_free(k, s - w / 2, s + w / 2, 0, h):
            continue
        T = room.frames[k] @ yaw_pose(0, (s, d / 2 + 0.02 + 0.04 * rng.random(), 0))
        rect = footprint(T, w, d)
        if room.floor_free(rect, 0.03):
            room.blocks.append((k, s - w / 2, s + w / 2, 0, h))
            if h < 1.25:
                lay.low_items.append((k, s, w, h))
            return T, rect
    return None


def _in_room(lay: Layout, w, d, free_zone):
    """(pose, floor rectangle) of a ``w`` x ``d`` item on free floor outside ``free_zone``,
    mostly aligned with the walls; None after 25 tries."""
    rng, room = lay.rng, lay.room
    for _try in range(25):
        xy = rng.uniform(room.lo[:2] + 0.4, room.hi[:2] - 0.4)
        yaw = rng.uniform(0, 2 * np.pi) if rng.random() < 0.4 else rng.integers(4) * np.pi / 2 + rng.normal(0, 0.05)
        T = yaw_pose(yaw, (xy[0], xy[1], 0))
        rect = footprint(T, w, d)
        if room.floor_free(rect, 0.25) and not overlap(rect, free_zone):
            return T, rect
    return None


def _chairs_around(lay: Layout, table_geo: Geo, T: np.ndarray, placed: int, num_objects: int,
                   free_zone) -> int:
    """Chairs facing the table ``table_geo`` at ``T`` on 1-4 of its sides while fewer than
    ``num_objects`` are placed; returns the new count."""
    rng, room = lay.rng, lay.room
    table_rect = room.rects.pop()
    _, thi = table_geo.bounds()
    for side in rng.permutation(4)[: int(rng.integers(1, 5))]:
        if placed >= num_objects:
            break
        gc, (cw, cd, ch) = chair(lay.pal, rng)
        off = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]][side], float)
        dist = (thi[1] if side % 2 == 0 else thi[0]) + cd * rng.uniform(0.0, 0.5)
        lp = off * dist
        yaw_c = np.arctan2(off[0], -off[1])  # the chair's front (+y) faces the table
        Tchair = T @ yaw_pose(yaw_c + rng.normal(0, 0.15), (lp[0], lp[1], 0))
        r = footprint(Tchair, cw, cd)
        if room.floor_free(r, 0.02) and not overlap(r, free_zone):
            room.rects.append(r)
            lay.add_object("chair", gc, Tchair)
            placed += 1
    room.rects.append(table_rect)
    return placed


def add_rug(lay: Layout, centre) -> None:
    """Sometimes a rug under the free zone's ``centre`` (kept when it fits in the room)."""
    rng, room = lay.rng, lay.room
    if rng.random() < 0.6:
        rw, rd = rng.uniform(1.2, 2.5), rng.uniform(0.8, 1.8)
        gr = Geo()
        gr.box(lay.pal.get("rug", 1), (0, 0, 0.005), (rw, rd, 0.01), skip=("-z",), rng=rng)
        Tr = yaw_pose(rng.normal(0, 0.1) + rng.integers(2) * np.pi / 2, (centre[0], centre[1], 0))
        r = footprint(Tr, rw, rd)
        if r[0] > room.lo[0] and r[1] > room.lo[1] and r[2] < room.hi[0] and r[3] < room.hi[1]:
            lay.geo.extend(gr, Tr)


def add_floor_things(lay: Layout, clutter: float) -> None:
    """Small things on the floor (bags, shoes, balls, books, boxes, bottles), about
    ``6 * clutter`` of them."""
    rng, room = lay.rng, lay.room
    for _ in range(int(rng.poisson(6 * clutter))):
        gf = Geo()
        ext = floor_thing(gf, lay.pal, rng)
        for _try in range(10):
            xy = rng.uniform(room.lo[:2] + ext, room.hi[:2] - ext)
            Tf = yaw_pose(rng.uniform(0, 2 * np.pi), (xy[0], xy[1], 0))
            r = footprint(Tf, 2 * ext, 2 * ext)
            if room.floor_free(r, 0.02):
                room.rects.append(r)
                lay.geo.extend(gf, Tf)
                break


def add_lights(lay: Layout, num_lights: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ceiling lights, pendants or flush fixtures, each carrying a point light; returns
    (positions (L, 3), intensities (L, 3), ambient (3,))."""
    rng, pal, room, H = lay.rng, lay.pal, lay.room, lay.height
    light_pos, light_rgb = [], []
    for i in range(num_lights):
        for _try in range(30):
            xy = rng.uniform(room.lo[:2] + 0.5, room.hi[:2] - 0.5)
            if all(np.hypot(*(xy - p[:2])) > 1.0 for p in light_pos):
                break
        gl = Geo()
        sm = pal.get("shade", 1)
        if rng.random() < 0.5:  # pendant
            drop = rng.uniform(0.3, min(0.7, H - 2.0))
            sr = rng.uniform(0.12, 0.25)
            gl.frustum(pal.get("dark", 1), (0, 0, H - drop), 0.004, 0.004, drop, n=6, caps=(False, False))
            gl.frustum(sm, (0, 0, H - drop - 0.18), sr, sr * 0.4, 0.2, n=20, caps=(False, False))
            p = np.array([xy[0], xy[1], H - drop - 0.12])
        else:  # flush fixture
            sr = rng.uniform(0.15, 0.3)
            gl.frustum(sm, (0, 0, H - 0.06), sr, sr, 0.06, n=24, caps=(True, False))
            p = np.array([xy[0], xy[1], H - 0.15])
        lay.geo.extend(gl, yaw_pose(0, (xy[0], xy[1], 0)))
        temp = rng.uniform(0, 1)  # warm .. cool white
        rgb = np.array([1.0, 0.86 + 0.12 * temp, 0.68 + 0.3 * temp])
        light_pos.append(p)
        light_rgb.append(rgb * rng.uniform(2.0, 5.0))
    light_pos, light_rgb = np.array(light_pos).reshape(-1, 3), np.array(light_rgb).reshape(-1, 3)
    mean_rgb = light_rgb.mean(0) if len(light_rgb) else np.ones(3)
    ambient = mean_rgb * max(1, len(light_rgb)) / H ** 2 * rng.uniform(0.15, 0.3)
    return light_pos, light_rgb, ambient
