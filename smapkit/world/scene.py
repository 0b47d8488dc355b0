"""Procedural indoor rooms: walls, floor, ceiling, doors, windows, pictures, furniture, clutter.

:func:`generate_scene` builds a :class:`Scene` deterministically from a seed. A room is an
axis-aligned box (world z up, floor at z = 0, xy centred on the origin) furnished with
tables on legs, chairs, shelves full of books and objects, cabinets, sofas, desks with
monitors, plants, lamps, boxes, rugs and small clutter; walls carry doors, windows,
radiators, pictures and switches. Lights are ceiling fixtures (pendants or flush lamps).

Geometry is a triangle soup with per-corner texture coordinates in metres and one material
per triangle (see :mod:`smapkit.world.materials`); :mod:`smapkit.world.render` shades it.

The parts: :mod:`~smapkit.world.shapes` (triangle soups and primitives),
:mod:`~smapkit.world.palette` (materials by role), :mod:`~smapkit.world.furniture` (the
pieces), :mod:`~smapkit.world.layout` (the room's box, occupancy, shell, furniture
placement, lights), :mod:`~smapkit.world.walls` (door, windows and other wall items) and
:mod:`~smapkit.world.views` (camera poses); this module holds the scene model and assembles
them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from smapkit.core.types import Mesh
from smapkit.world import materials as M
from smapkit.world.layout import Layout, add_floor_things, add_furniture, add_lights, add_rug, add_shell
from smapkit.world.views import look_at
from smapkit.world.walls import add_cork_board, add_door, add_wall_decorations, add_wall_shelves, add_windows


@dataclass(frozen=True)
class SceneConfig:
    """How rooms are drawn. Sizes are metres (x, y, z = height)."""

    room_size_min: tuple[float, float, float] = (3.5, 3.0, 2.4)
    room_size_max: tuple[float, float, float] = (7.0, 6.0, 3.0)
    num_objects: int = 14           # furniture items on the floor (a chair counts as one)
    num_lights: int = 3             # ceiling fixtures, each a point light casting shadows
    photo_texture_share: float = 0.4  # share of material picks that use a photographic texture
    num_pictures: tuple[int, int] = (3, 6)   # posters / framed photos on the walls (min, max)
    num_windows: tuple[int, int] = (0, 2)
    clutter: float = 1.0            # scales the number of small objects on tables, shelves, floor
    free_zone_radius: float = 0.6   # half-size (m) of a square kept free of furniture for the camera


@dataclass
class Scene:
    """A generated room.

    Attributes:
        seed, config: what generated it.
        room_min, room_max: (3,) corners of the room's inner box.
        corners: (M, 3, 3) float32 triangle corners (world).
        uvs: (M, 3, 2) float32 texture coordinates in metres per corner.
        tri_material: (M,) int32 index into ``materials``.
        materials: list of :class:`~smapkit.world.materials.Material`.
        light_pos: (L, 3) point-light positions; light_rgb: (L, 3) linear intensities
            (irradiance at 1 m).
        ambient_rgb: (3,) ambient irradiance standing in for inter-reflection.
        objects: list of (name, lo (3,), hi (3,)) axis-aligned boxes of furniture and wall items.
        num_shell_triangles: the first triangles are the room's shell (floor, ceiling, walls).
    """

    seed: int
    room_min: np.ndarray
    room_max: np.ndarray
    corners: np.ndarray
    uvs: np.ndarray
    tri_material: np.ndarray
    materials: list
    light_pos: np.ndarray
    light_rgb: np.ndarray
    ambient_rgb: np.ndarray
    objects: list
    config: SceneConfig = field(default_factory=SceneConfig)
    num_shell_triangles: int = 0  # the first triangles are floor, ceiling, walls, baseboards
    _rc: object = field(default=None, repr=False, compare=False)

    def __getstate__(self):  # the ray caster is rebuilt on demand after unpickling
        state = dict(self.__dict__)
        state["_rc"] = None
        return state

    @property
    def num_triangles(self) -> int:
        return int(self.corners.shape[0])

    def raycasting_scene(self):
        """Ray caster of all triangles (:mod:`smapkit.world.raycast`; built once, cached)."""
        if self._rc is None:
            from smapkit.world.raycast import make_raycaster

            self._rc = make_raycaster(self.corners)
        return self._rc

    def mesh(self) -> Mesh:
        """Ground-truth mesh with shared vertices; colours are the sRGB display colour of each
        triangle's material's mean albedo (float [0, 1])."""
        albedo = np.stack([m.mean_albedo for m in self.materials]) ** (1 / M.GAMMA)
        col = np.repeat(albedo[self.tri_material], 3, axis=0)
        pos = self.corners.reshape(-1, 3).astype(np.float64)
        key = np.concatenate([np.round(pos, 5), np.round(col, 4)], axis=1)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        return Mesh(vertices=pos[first], triangles=inverse.reshape(-1, 3).astype(np.int64),
                    vertex_colors=col[first])

    def objects_bounds(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Axis-aligned (lo, hi) boxes of the furniture and wall items (look-at targets);
        doors are left out (a door fills a view with one flat panel)."""
        return [(lo.copy(), hi.copy()) for name, lo, hi in self.objects if name != "wall:door"]

    def object_share(self, eye: np.ndarray, targets: np.ndarray, fov_deg: float = 65.0,
                     w: int = 16, h: int = 12, min_depth: float = 0.8) -> np.ndarray:
        """Share of a coarse ``w`` x ``h`` view from ``eye`` (3,) toward each of ``targets``
        (N, 3) whose rays hit furniture or wall items (not the bare floor, ceiling, walls) at
        least ``min_depth`` m away: (N,) in [0, 1]. Look-at choosers use it to avoid views of
        bare walls and close-ups that fill the frame with one surface."""
        eye = np.asarray(eye, np.float64)
        targets = np.asarray(targets, np.float64).reshape(-1, 3)
        f = w / (2 * np.tan(np.radians(fov_deg) / 2))
        u, v = np.meshgrid(np.arange(w) - (w - 1) / 2, np.arange(h) - (h - 1) / 2)
        cam = np.stack([u.ravel() / f, v.ravel() / f, np.ones(u.size)], 1)           # (w h, 3)
        R = np.stack([look_at(eye, t)[:3, :3] if np.linalg.norm(t - eye) > 1e-6 else np.eye(3)
                      for t in targets])                                             # (N, 3, 3)
        d = np.einsum("nij,kj->nki", R, cam).reshape(-1, 3)
        rays = np.concatenate([np.broadcast_to(eye, d.shape), d], 1).astype(np.float32)
        hit = self.raycasting_scene().cast_rays(rays)
        ids = hit["primitive_ids"].astype(np.int64)
        t = hit["t_hit"]
        ok = np.isfinite(t) & (ids >= self.num_shell_triangles) & (t >= min_depth)
        return ok.reshape(len(targets), -1).mean(axis=1)

    def free_space(self, points: np.ndarray, margin: float = 0.3) -> np.ndarray:
        """(N, 3) points -> (N,) bool: inside the room and at least ``margin`` m from every
        surface. Points inside a floor item's bounding box count as occupied (conservative:
        the space under a table is not free)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        ok = np.all((p >= self.room_min + margin) & (p <= self.room_max - margin), axis=1)
        for name, lo, hi in self.objects:
            if name.startswith("wall:"):
                continue
            ok &= ~np.all((p > lo - margin) & (p < hi + margin), axis=1)
        if ok.any():
            dist = self.raycasting_scene().compute_distance(p[ok])
            idx = np.nonzero(ok)[0]
            ok[idx] = dist >= margin
        return ok


def generate_scene(seed: int, config: SceneConfig = SceneConfig()) -> Scene:
    """A furnished room, deterministic from ``seed``. The steps draw from one generator in
    this order; reordering them (or their draws) changes every room."""
    rng = np.random.default_rng([int(seed), 7321])
    size = rng.uniform(config.room_size_min, config.room_size_max)
    lay = Layout(rng, size, config.photo_texture_share, config.clutter)
    n_shell = add_shell(lay)
    add_door(lay)
    add_windows(lay, config.num_windows)
    centre = add_furniture(lay, config.num_objects, config.free_zone_radius)
    add_rug(lay, centre)
    add_floor_things(lay, config.clutter)
    add_wall_shelves(lay)
    add_cork_board(lay)
    add_wall_decorations(lay, config.num_pictures)
    light_pos, light_rgb, ambient = add_lights(lay, config.num_lights)

    corners, uvs, mats = lay.geo.arrays()
    return Scene(seed=int(seed), room_min=lay.room.lo, room_max=lay.room.hi, corners=corners.astype(np.float32),
                 uvs=uvs.astype(np.float32), tri_material=mats.astype(np.int32), materials=lay.pal.materials,
                 light_pos=light_pos, light_rgb=light_rgb, ambient_rgb=ambient, objects=lay.objects, config=config,
                 num_shell_triangles=int(n_shell))
