"""Procedural indoor rooms: walls, floor, ceiling, doors, windows, pictures, furniture, clutter.

:func:`generate_scene` builds a :class:`Scene` deterministically from a seed. A room is an
axis-aligned box (world z up, floor at z = 0, xy centred on the origin) furnished with
tables on legs, chairs, shelves full of books and objects, cabinets, sofas, desks with
monitors, plants, lamps, boxes, rugs and small clutter; walls carry doors, windows,
radiators, pictures and switches. Lights are ceiling fixtures (pendants or flush lamps).

Geometry is a triangle soup with per-corner texture coordinates in metres and one material
per triangle (see :mod:`smapkit.world.materials`); :mod:`smapkit.world.render` shades it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from smapkit.core.types import Mesh
from smapkit.world import materials as M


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


# ============================================================================ geometry

_E = np.eye(3)


class _Geo:
    """Triangle soup under construction: corners (n, 3, 3), uvs (n, 3, 2) metres, material (n,)."""

    def __init__(self):
        self.tri, self.uv, self.mat = [], [], []

    def add(self, tri, uv, mat: int, T: np.ndarray | None = None, uv_offset=(0.0, 0.0)):
        tri = np.asarray(tri, np.float64).reshape(-1, 3, 3)
        uv = _planar_uv(tri) if uv is None else np.asarray(uv, np.float64).reshape(-1, 3, 2)
        if T is not None:
            tri = tri @ T[:3, :3].T + T[:3, 3]
        self.tri.append(tri)
        self.uv.append(uv + np.asarray(uv_offset))
        self.mat.append(np.full(tri.shape[0], mat, np.int32))

    def extend(self, other: "_Geo", T: np.ndarray):
        for tri, uv, mat in zip(other.tri, other.uv, other.mat):
            self.tri.append(tri @ T[:3, :3].T + T[:3, 3])
            self.uv.append(uv)
            self.mat.append(mat)

    def arrays(self):
        """(corners, uvs, materials) without degenerate (zero-area) triangles."""
        if not self.tri:
            return np.zeros((0, 3, 3)), np.zeros((0, 3, 2)), np.zeros(0, np.int32)
        tri, uv, mat = np.concatenate(self.tri), np.concatenate(self.uv), np.concatenate(self.mat)
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        keep = area > 1e-10
        return tri[keep], uv[keep], mat[keep]

    def bounds(self, T: np.ndarray | None = None):
        tri = np.concatenate(self.tri).reshape(-1, 3)
        if T is not None:
            tri = tri @ T[:3, :3].T + T[:3, 3]
        return tri.min(0), tri.max(0)

    # -- primitives (local coordinates) ------------------------------------------------

    def box(self, mat, center, size, skip=(), rng=None):
        """Axis-aligned box; each face's texture u runs along its longer side."""
        c, s = np.asarray(center, float), np.asarray(size, float)
        tris, uvs = [], []
        for k in range(3):
            for sign in (1, -1):
                if ("+" if sign > 0 else "-") + "xyz"[k] in skip:
                    continue
                a, b = (k + 1) % 3, (k + 2) % 3
                if sign < 0:
                    a, b = b, a
                la, lb = s[a], s[b]
                p0 = c + _E[k] * sign * s[k] / 2 - _E[a] * la / 2 - _E[b] * lb / 2
                q = [p0, p0 + _E[a] * la, p0 + _E[a] * la + _E[b] * lb, p0 + _E[b] * lb]
                t = [(0, 0), (la, 0), (la, lb), (0, lb)]
                if lb > la:
                    t = [(v, u) for u, v in t]
                tris += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
                uvs += [[t[0], t[1], t[2]], [t[0], t[2], t[3]]]
        off = rng.uniform(0, 5, 2) if rng is not None else (0.0, 0.0)
        self.add(tris, uvs, mat, uv_offset=off)

    def quad(self, mat, p0, u, v, uv_offset=(0.0, 0.0)):
        """Parallelogram p0, p0+u, p0+u+v, p0+v; texture u along ``u``, v along ``v``."""
        p0, u, v = (np.asarray(x, float) for x in (p0, u, v))
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        q = [p0, p0 + u, p0 + u + v, p0 + v]
        t = [(0, 0), (lu, 0), (lu, lv), (0, lv)]
        self.add([[q[0], q[1], q[2]], [q[0], q[2], q[3]]], [[t[0], t[1], t[2]], [t[0], t[2], t[3]]],
                 mat, uv_offset=uv_offset)

    def frustum(self, mat, center_bottom, r0, r1, h, n=20, caps=(True, True), rng=None):
        """Cylinder / cone frustum along z: radius r0 at the bottom, r1 at the top."""
        c = np.asarray(center_bottom, float)
        a = np.linspace(0, 2 * np.pi, n + 1)
        ca, sa = np.cos(a), np.sin(a)
        bot = c + np.stack([r0 * ca, r0 * sa, np.zeros_like(a)], 1)
        top = c + np.stack([r1 * ca, r1 * sa, np.full_like(a, h)], 1)
        rm = 0.5 * (r0 + r1)
        tris, uvs = [], []
        for i in range(n):
            u0, u1 = a[i] * rm, a[i + 1] * rm
            tris += [[bot[i], bot[i + 1], top[i + 1]], [bot[i], top[i + 1], top[i]]]
            uvs += [[(u0, 0), (u1, 0), (u1, h)], [(u0, 0), (u1, h), (u0, h)]]
            if caps[0] and r0 > 0:
                tris.append([c, bot[i + 1], bot[i]])
                uvs.append([(0, 0), (r0 * ca[i + 1], r0 * sa[i + 1]), (r0 * ca[i], r0 * sa[i])])
            if caps[1] and r1 > 0:
                ct = c + [0, 0, h]
                tris.append([ct, top[i], top[i + 1]])
                uvs.append([(0, 0), (r1 * ca[i], r1 * sa[i]), (r1 * ca[i + 1], r1 * sa[i + 1])])
        off = rng.uniform(0, 5, 2) if rng is not None else (0.0, 0.0)
        self.add(tris, uvs, mat, uv_offset=off)

    def blob(self, mat, center, size, exponent=0.3, nu=16, nv=10):
        """Superellipsoid (rounded box for cushions and mattresses; ``exponent`` 1 = ellipsoid)."""
        c, s = np.asarray(center, float), np.asarray(size, float) / 2
        th = np.linspace(-np.pi / 2, np.pi / 2, nv + 1)
        ph = np.linspace(-np.pi, np.pi, nu + 1)
        T, P = np.meshgrid(th, ph, indexing="ij")

        def spow(x, e):
            return np.sign(x) * np.abs(x) ** e

        pts = c + np.stack([s[0] * spow(np.cos(T), exponent) * spow(np.cos(P), exponent),
                            s[1] * spow(np.cos(T), exponent) * spow(np.sin(P), exponent),
                            s[2] * spow(np.sin(T), exponent)], -1)
        tris = []
        for i in range(nv):
            for j in range(nu):
                a, b, cc, d = pts[i, j], pts[i, j + 1], pts[i + 1, j + 1], pts[i + 1, j]
                tris += [[a, b, cc], [a, cc, d]]
        tris = np.asarray(tris)
        area = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
        tris = tris[area > 1e-10]
        self.add(tris, _planar_uv(tris), mat)

    def leaf(self, mat, base, direction, length, width, side):
        d = np.asarray(direction, float)
        d /= np.linalg.norm(d)
        sd = np.asarray(side, float)
        sd = sd - d * (sd @ d)
        sd /= np.linalg.norm(sd) + 1e-12
        b = np.asarray(base, float)
        droop = np.array([0, 0, -0.25 * length])
        q = [b, b + d * length * 0.4 + sd * width / 2, b + d * length + droop, b + d * length * 0.4 - sd * width / 2]
        t = [(0, 0), (length * 0.4, width / 2), (length, 0), (length * 0.4, -width / 2)]
        self.add([[q[0], q[1], q[2]], [q[0], q[2], q[3]]], [[t[0], t[1], t[2]], [t[0], t[2], t[3]]], mat)


def _planar_uv(tris: np.ndarray) -> np.ndarray:
    """Per-triangle planar projection along the dominant normal axis -> (n, 3, 2) uv."""
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    k = np.argmax(np.abs(n), axis=1)
    keep = np.array([[1, 2], [2, 0], [0, 1]])[k]
    return np.take_along_axis(tris, keep[:, None, :].repeat(3, 1), axis=2)


def _pose(yaw: float, t) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


# ============================================================================ materials


class _Palette:
    """The scene's materials, created on demand per role and reused (rooms have sets)."""

    # plain walls stay painted plaster: photo wallpaper reads as fine noise from across a room
    PHOTO_ROLES = {"accent", "floor", "wood", "fabric", "rug", "box", "plastic"}

    def __init__(self, rng: np.random.Generator, photo_share: float):
        self.rng = rng
        self.photo_share = photo_share if M.photo_names() else 0.0
        self.materials: list = []
        self.by_role: dict = {}
        self.clutter = 1.0

    def add(self, mat) -> int:
        self.materials.append(mat)
        return len(self.materials) - 1

    def get(self, role: str, variants: int = 2) -> int:
        """A material for ``role``; up to ``variants`` different ones per scene."""
        have = self.by_role.setdefault(role, [])
        if len(have) < variants and (not have or self.rng.random() < 0.5):
            have.append(self.add(self._make(role)))
        return have[int(self.rng.integers(len(have)))]

    def _make(self, role: str):
        r = self.rng
        if role in self.PHOTO_ROLES and r.random() < self.photo_share:
            colour = {"wall": None, "accent": None, "floor": M.WOOD_COLOURS[r.integers(len(M.WOOD_COLOURS))],
                      "wood": M.WOOD_COLOURS[r.integers(len(M.WOOD_COLOURS))],
                      "fabric": M.FABRIC_COLOURS[r.integers(len(M.FABRIC_COLOURS))],
                      "rug": M.FABRIC_COLOURS[r.integers(len(M.FABRIC_COLOURS))],
                      "box": (0.62, 0.46, 0.30),
                      "plastic": M.OBJECT_COLOURS[r.integers(len(M.OBJECT_COLOURS))]}[role]
            scale = {"wall": r.uniform(1.0, 2.5), "accent": r.uniform(1.2, 2.0), "floor": r.uniform(0.8, 2.0),
                     "rug": r.uniform(0.4, 1.2)}.get(role, r.uniform(0.3, 0.8))
            # large surfaces use the texture photos (brick, grass, gravel; walls only faintly,
            # like textured wallpaper); objects use crops of the other photos, like printed
            # packaging or patterned upholstery (a brick photo on a cushion reads as noise)
            surf = M.photo_names("surface")
            pics = [n for n in M.photo_names("picture") if n != "colorwheel"]
            name, contrast = (str(r.choice(pics)) if pics else None), None
            if role == "wall" and surf:
                name, contrast = str(r.choice(surf)), r.uniform(0.06, 0.16)
            elif role == "accent" and "brick" in surf:
                name, contrast = "brick", r.uniform(0.5, 0.9)
            elif role in ("floor", "rug") and surf:  # faint: speckled vinyl, terrazzo, coir mats
                name, contrast = str(r.choice(surf)), r.uniform(0.1, 0.22)
            return M.photo_surface(r, colour=colour, name=name, scale_m=scale, contrast=contrast)
        if role in ("wall", "ceiling"):
            return M.plaster(r, M.PAINT_COLOURS[0] if role == "ceiling" and r.random() < 0.7 else None)
        if role == "accent":
            return [M.tiles, lambda g: M.wood(g, planks=True), M.plaster, M.marble][r.integers(4)](r)
        if role == "floor":
            return [lambda g: M.wood(g, planks=True), M.tiles, M.carpet, M.marble,
                    lambda g: M.wood(g, planks=True)][r.integers(5)](r)
        if role == "wood":
            return M.wood(r)
        if role == "fabric":
            return M.fabric(r)
        if role == "rug":
            return M.carpet(r)
        if role == "box":
            return M.cardboard(r)
        if role == "metal":
            return M.metal(r)
        if role == "stone":
            return M.marble(r)
        if role == "books":
            return M.book_spines(r)
        if role == "leaves":
            return M.leaves(r)
        if role == "white":
            return M.plain(r, (0.9, 0.9, 0.88))
        if role == "dark":
            return M.plain(r, (0.06, 0.06, 0.07))
        if role == "plastic":
            return M.plain(r, M.OBJECT_COLOURS[r.integers(len(M.OBJECT_COLOURS))])
        if role == "soil":
            return M.plain(r, (0.18, 0.13, 0.09), grain=0.25)
        if role == "shade":
            return M.lamp_shade(r)
        if role == "window":
            return M.window_view(r)
        if role == "screen":
            return M.photo_surface(r, colour=(0.4, 0.45, 0.55), scale_m=0.5) if M.photo_names() else M.plain(r, (0.1, 0.12, 0.15))
        if role == "checker":
            return M.checker(r)
        raise ValueError(role)


# ============================================================================ furniture
# Each builder returns a local _Geo with the footprint centred on the origin, floor at z=0,
# the front facing +y, plus its (width, depth, height).


def _legs(g, mat, w, d, h, t, inset, round_legs, rng):
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (w / 2 - inset - t / 2), sy * (d / 2 - inset - t / 2)
            if round_legs:
                g.frustum(mat, (x, y, 0), t / 2, t / 2 * rng.uniform(0.7, 1.0), h, n=10, caps=(False, False))
            else:
                g.box(mat, (x, y, h / 2), (t, t, h), skip=("-z",), rng=rng)


def _clutter(g, pal, rng, x0, x1, y0, y1, z, n):
    """Small objects on a surface rectangle at height z (local coordinates)."""
    placed = []
    for _ in range(int(n)):
        kind = rng.integers(9)
        r = rng.uniform(0.03, 0.06)
        ext = {0: 0.09, 1: 0.05, 2: 0.14, 3: 0.16, 4: 0.12, 5: 0.09, 6: 0.15, 7: 0.18, 8: 0.07}[kind]
        for _try in range(8):
            x, y = rng.uniform(x0 + ext, x1 - ext), rng.uniform(y0 + ext, y1 - ext)
            if x1 - x0 < 2 * ext or y1 - y0 < 2 * ext:
                return
            if all(np.hypot(x - px, y - py) > ext + pe for px, py, pe in placed):
                break
        else:
            continue
        placed.append((x, y, ext))
        if kind == 0:  # mug with handle
            m = pal.get("plastic", 4)
            g.frustum(m, (x, y, z), r, r * 1.05, rng.uniform(0.08, 0.11), n=14, caps=(True, False))
            g.box(m, (x + r + 0.01, y, z + 0.05), (0.02, 0.012, 0.05))
        elif kind == 1:  # bottle
            m = pal.get("plastic", 4)
            hb = rng.uniform(0.15, 0.28)
            g.frustum(m, (x, y, z), r * 0.8, r * 0.8, hb, n=12)
            g.frustum(m, (x, y, z + hb), r * 0.8, 0.012, 0.05, n=10, caps=(False, False))
            g.frustum(m, (x, y, z + hb + 0.05), 0.012, 0.012, 0.04, n=8)
        elif kind == 2:  # lying book(s)
            hz = z
            for _ in range(int(rng.integers(1, 4))):
                s = (rng.uniform(0.15, 0.25), rng.uniform(0.11, 0.17), rng.uniform(0.015, 0.04))
                gb = _Geo()
                gb.box(pal.get("plastic", 4) if rng.random() < 0.5 else pal.get("books", 2), (0, 0, s[2] / 2), s, rng=rng)
                g.extend(gb, _pose(rng.uniform(-0.4, 0.4), (x, y, hz)))
                hz += s[2]
        elif kind == 3:  # paper sheet(s)
            w, d = 0.21, 0.297
            m = _paper(pal, rng, w)
            gp = _Geo()
            gp.quad(m, (-w / 2, d / 2, 0.001), (w, 0, 0), (0, -d, 0))
            g.extend(gp, _pose(rng.uniform(0, 2 * np.pi), (x, y, z)))
        elif kind == 4:  # bowl with fruit
            g.frustum(pal.get("plastic", 4), (x, y, z), 0.05, 0.1, 0.06, n=16, caps=(True, False))
            fm = pal.get("plastic", 4)
            for k in range(int(rng.integers(1, 4))):
                a = rng.uniform(0, 2 * np.pi)
                g.blob(fm, (x + 0.03 * np.cos(a), y + 0.03 * np.sin(a), z + 0.07), (0.07, 0.07, 0.07), 1.0, 10, 6)
        elif kind == 5:  # small box
            s = rng.uniform(0.05, 0.14, 3)
            gb = _Geo()
            gb.box(pal.get("box", 2) if rng.random() < 0.5 else pal.get("plastic", 4), (0, 0, s[2] / 2), s, rng=rng)
            g.extend(gb, _pose(rng.uniform(0, np.pi), (x, y, z)))
        elif kind == 6:  # laptop / keyboard
            gl = _Geo()
            m = pal.get("dark", 1) if rng.random() < 0.6 else pal.get("metal", 2)
            gl.box(m, (0, 0, 0.01), (0.32, 0.22, 0.02))
            if rng.random() < 0.6:
                gl.add(_box_tris_tilted((0, -0.11, 0.02), 0.32, 0.21, 0.008, -1.9), None, m)
            g.extend(gl, _pose(rng.uniform(-0.5, 0.5), (x, y, z)))
        elif kind == 7:  # vase / pot with leaves
            hv = rng.uniform(0.1, 0.22)
            g.frustum(pal.get("plastic", 4), (x, y, z), r, r * 1.3, hv, n=14, caps=(True, False))
            lm = pal.get("leaves", 2)
            for _ in range(int(rng.integers(5, 12))):
                a = rng.uniform(0, 2 * np.pi)
                g.leaf(lm, (x, y, z + hv), (np.cos(a), np.sin(a), rng.uniform(0.5, 2.0)),
                       rng.uniform(0.08, 0.18), rng.uniform(0.03, 0.06), (-np.sin(a), np.cos(a), 0))
        else:  # can / candle / ball
            if rng.random() < 0.5:
                g.frustum(pal.get("plastic", 4), (x, y, z), 0.033, 0.033, 0.115, n=12)
            else:
                g.blob(pal.get("plastic", 4), (x, y, z + 0.05), (0.1, 0.1, 0.1), 1.0, 12, 8)


def _paper(pal, rng, width):
    """A printed sheet (scikit-image's page / text photos); up to 3 per scene, reused."""
    have = pal.by_role.setdefault("paper", [])
    if len(have) >= 3 or (have and rng.random() < 0.5):
        return have[int(rng.integers(len(have)))]
    names = [n for n in ("page", "text") if n in M.photo_names()]
    if names:
        mat, _ = M.picture(rng, width, name=str(rng.choice(names)))
    else:
        mat = M.plain(rng, (0.92, 0.92, 0.9))
    have.append(pal.add(mat))
    return have[-1]


def _box_tris_tilted(hinge, w, d, t, angle):
    """A thin panel (laptop lid) hinged at ``hinge`` along x, rotated by ``angle`` about x."""
    g = _Geo()
    g.box(0, (0, d / 2, t / 2), (w, d, t))
    tri, uv, _ = g.arrays()
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return tri @ R.T + np.asarray(hinge)


def table(pal, rng, round_top=None):
    g = _Geo()
    round_top = rng.random() < 0.25 if round_top is None else round_top
    h = rng.uniform(0.70, 0.78)
    top_t = rng.uniform(0.025, 0.05)
    top = pal.get("wood", 3) if rng.random() < 0.8 else pal.get("stone", 1)
    legm = pal.get("metal", 2) if rng.random() < 0.5 else top
    if round_top:
        r = rng.uniform(0.4, 0.6)
        w = d = 2 * r
        g.frustum(top, (0, 0, h - top_t), r, r, top_t, n=32, rng=rng)
        g.frustum(legm, (0, 0, 0.03), 0.03, 0.03, h - top_t - 0.03, n=10, caps=(False, False))
        g.frustum(legm, (0, 0, 0), r * 0.6, r * 0.55, 0.03, n=20)
        rect = (-r * 0.65, r * 0.65, -r * 0.65, r * 0.65)
    else:
        w, d = rng.uniform(0.9, 1.8), rng.uniform(0.6, 1.0)
        g.box(top, (0, 0, h - top_t / 2), (w, d, top_t), rng=rng)
        t = rng.uniform(0.035, 0.07)
        inset = rng.uniform(0.02, 0.1)
        _legs(g, legm, w, d, h - top_t, t, inset, rng.random() < 0.4, rng)
        if rng.random() < 0.5:  # apron boards under the top
            ah = rng.uniform(0.06, 0.1)
            for sy in (-1, 1):
                g.box(legm, (0, sy * (d / 2 - inset - t / 2), h - top_t - ah / 2), (w - 2 * inset - 2 * t, 0.02, ah))
            for sx in (-1, 1):
                g.box(legm, (sx * (w / 2 - inset - t / 2), 0, h - top_t - ah / 2), (0.02, d - 2 * inset - 2 * t, ah))
        rect = (-w / 2, w / 2, -d / 2, d / 2)
    _clutter(g, pal, rng, *rect, h, rng.poisson(3.0 * pal.clutter))
    return g, (w, d, h)


def chair(pal, rng):
    g = _Geo()
    if rng.random() < 0.3:  # office chair: star base, column, padded seat and back
        fm, mm = pal.get("fabric", 3), pal.get("dark", 1)
        sh = rng.uniform(0.44, 0.52)
        for k in range(5):
            a = 2 * np.pi * k / 5
            gl = _Geo()
            gl.box(mm, (0.15, 0, 0.05), (0.3, 0.04, 0.03))
            gl.blob(mm, (0.29, 0, 0.025), (0.05, 0.05, 0.05), 1.0, 8, 5)
            g.extend(gl, _pose(a, (0, 0, 0)))
        g.frustum(mm, (0, 0, 0.06), 0.025, 0.025, sh - 0.1, n=10, caps=(False, False))
        g.blob(fm, (0, 0, sh - 0.02), (0.48, 0.46, 0.08), 0.25)
        g.box(mm, (0, -0.22, sh + 0.1), (0.04, 0.03, 0.25))
        g.blob(fm, (0, -0.24, sh + 0.33), (0.44, 0.07, 0.42), 0.3)
        return g, (0.6, 0.6, sh + 0.55)
    w = d = rng.uniform(0.4, 0.5)
    sh = rng.uniform(0.43, 0.48)
    frame = pal.get("wood", 3) if rng.random() < 0.6 else pal.get("metal", 2)
    seat = pal.get("fabric", 3) if rng.random() < 0.5 else frame
    t = rng.uniform(0.025, 0.04)
    _legs(g, frame, w, d, sh - 0.03, t, 0.01, rng.random() < 0.5, rng)
    g.box(seat, (0, 0, sh - 0.015), (w, d, 0.03), rng=rng)
    bh = rng.uniform(0.35, 0.5)
    for sx in (-1, 1):  # back uprights
        g.box(frame, (sx * (w / 2 - 0.01 - t / 2), -d / 2 + 0.01 + t / 2, sh + bh / 2), (t, t, bh))
    if rng.random() < 0.5:  # slats
        for k in range(int(rng.integers(2, 5))):
            g.box(frame, (0, -d / 2 + 0.02, sh + bh * (0.35 + 0.6 * k / 4)), (w - 0.04, 0.015, 0.04))
    else:
        g.box(seat, (0, -d / 2 + 0.025, sh + bh * 0.65), (w - 0.02, 0.02, bh * 0.6), rng=rng)
    if rng.random() < 0.4:  # stretchers between legs
        g.box(frame, (0, 0, 0.15), (w - 0.04, 0.015, 0.015))
    return g, (w, d, sh + bh)


def bookshelf(pal, rng):
    g = _Geo()
    w, d, h = rng.uniform(0.6, 1.6), rng.uniform(0.25, 0.4), rng.uniform(1.0, 2.1)
    m = pal.get("wood", 3) if rng.random() < 0.7 else pal.get("white", 1)
    t = 0.02
    for sx in (-1, 1):
        g.box(m, (sx * (w / 2 - t / 2), 0, h / 2), (t, d, h), rng=rng)
    g.box(m, (0, -d / 2 + 0.005, h / 2), (w - 2 * t, 0.01, h))
    n = int(rng.integers(2, 6))
    zs = np.linspace(0.05, h - t, n + 1)
    for z in zs:
        g.box(m, (0, 0, z), (w - 2 * t, d - 0.01, t))
    for z0, z1 in zip(zs[:-1], zs[1:]):
        _fill_shelf(g, pal, rng, -w / 2 + t, w / 2 - t, -d / 2 + 0.015, d / 2, z0 + t / 2, z1 - z0 - t)
    return g, (w, d, h)


def _fill_shelf(g, pal, rng, x0, x1, y0, y1, z, gap):
    """Books in rows with gaps, boxes and ornaments on one shelf board."""
    x = x0 + rng.uniform(0, 0.05)
    book_mats = [pal.get("plastic", 5) for _ in range(3)] + [pal.get("books", 2)]
    while x < x1 - 0.03:
        r = rng.random() * pal.clutter
        if r < 0.55:  # a run of upright books
            for _ in range(int(rng.integers(3, 15))):
                bw = rng.uniform(0.015, 0.05)
                if x + bw > x1:
                    break
                bh = min(gap - 0.01, rng.uniform(0.15, 0.32))
                bd = min(y1 - y0, rng.uniform(0.12, 0.25))
                g.box(book_mats[rng.integers(len(book_mats))], (x + bw / 2, y0 + bd / 2, z + bh / 2), (bw, bd, bh), rng=rng)
                x += bw + rng.uniform(0, 0.004)
        elif r < 0.7:  # box or basket
            bw = rng.uniform(0.12, 0.3)
            if x + bw > x1:
                break
            bh = min(gap - 0.02, rng.uniform(0.08, 0.25))
            g.box(pal.get("box", 2) if rng.random() < 0.5 else pal.get("plastic", 5),
                  (x + bw / 2, (y0 + y1) / 2, z + bh / 2), (bw, (y1 - y0) * 0.85, bh), rng=rng)
            x += bw + 0.01
        elif r < 0.85:  # vase / jar / ball
            rr = rng.uniform(0.03, 0.07)
            if x + 2 * rr > x1:
                break
            if rng.random() < 0.6:
                g.frustum(pal.get("plastic", 5), (x + rr, (y0 + y1) / 2, z), rr, rr * rng.uniform(0.6, 1.2),
                          min(gap - 0.02, rng.uniform(0.08, 0.25)), n=14)
            else:
                g.blob(pal.get("plastic", 5), (x + rr, (y0 + y1) / 2, z + rr), (2 * rr,) * 3, 1.0, 12, 8)
            x += 2 * rr + 0.02
        elif r < 0.92:  # stack of lying books
            s = (rng.uniform(0.15, 0.25), min(y1 - y0, rng.uniform(0.12, 0.2)))
            hz = z
            for _ in range(int(rng.integers(2, 6))):
                bt = rng.uniform(0.015, 0.04)
                if hz + bt > z + gap - 0.01 or x + s[0] > x1:
                    break
                g.box(book_mats[rng.integers(len(book_mats))], (x + s[0] / 2, y0 + s[1] / 2, hz + bt / 2), (s[0], s[1], bt), rng=rng)
                hz += bt
            x += s[0] + 0.01
        else:
            x += rng.uniform(0.05, 0.25)  # empty space


def cabinet(pal, rng, tall=False):
    g = _Geo()
    w, d = rng.uniform(0.6, 1.6), rng.uniform(0.4, 0.6)
    h = rng.uniform(1.6, 2.1) if tall else rng.uniform(0.5, 1.0)
    body = pal.get("wood", 3) if rng.random() < 0.5 else pal.get("white", 1)
    front = body if rng.random() < 0.6 else pal.get("plastic", 4)
    handle = pal.get("metal", 2)
    base = 0.08 if rng.random() < 0.5 else 0.0
    if base:
        _legs(g, handle, w, d, base, 0.03, 0.03, True, rng)
    g.box(body, (0, 0, base + (h - base) / 2), (w, d, h - base), rng=rng)
    if rng.random() < 0.5 and not tall:  # drawers
        nd = int(rng.integers(2, 5))
        hh = (h - base - 0.02) / nd
        for k in range(nd):
            zc = base + 0.01 + hh * (k + 0.5)
            g.box(front, (0, d / 2 + 0.008, zc), (w - 0.02, 0.016, hh - 0.008), rng=rng)
            g.box(handle, (0, d / 2 + 0.025, zc + hh * 0.2), (min(0.15, w * 0.3), 0.015, 0.015))
    else:
        nd = int(rng.integers(1, 3)) if w < 1.0 else int(rng.integers(2, 4))
        ww = (w - 0.02) / nd
        for k in range(nd):
            xc = -w / 2 + 0.01 + ww * (k + 0.5)
            g.box(front, (xc, d / 2 + 0.008, base + (h - base) / 2), (ww - 0.006, 0.016, h - base - 0.02), rng=rng)
            hx = xc + (ww / 2 - 0.05) * (1 if k % 2 == 0 else -1)
            g.box(handle, (hx, d / 2 + 0.025, base + (h - base) * (0.55 if tall else 0.75)), (0.015, 0.015, 0.12))
    if not tall:
        _clutter(g, pal, rng, -w / 2, w / 2, -d / 2, d / 2, h, rng.poisson(2.0 * pal.clutter))
    return g, (w, d, h)


def sofa(pal, rng, seats=None):
    g = _Geo()
    seats = int(rng.integers(1, 4)) if seats is None else seats
    cw = rng.uniform(0.5, 0.65)
    arm = rng.uniform(0.12, 0.22)
    w, d, h = seats * cw + 2 * arm, rng.uniform(0.8, 0.95), rng.uniform(0.75, 0.9)
    fm = pal.get("fabric", 3)
    cm = fm if rng.random() < 0.7 else pal.get("fabric", 3)
    lm = pal.get("dark", 1) if rng.random() < 0.5 else pal.get("wood", 3)
    _legs(g, lm, w, d, 0.08, 0.04, 0.03, rng.random() < 0.5, rng)
    g.blob(fm, (0, 0, 0.08 + 0.15), (w, d, 0.3), 0.2)
    g.blob(fm, (0, -d / 2 + 0.1, 0.35 + (h - 0.35) / 2), (w, 0.2, h - 0.33), 0.2)
    for sx in (-1, 1):
        g.blob(fm, (sx * (w / 2 - arm / 2), 0.02, 0.08 + 0.3), (arm, d - 0.04, 0.6), 0.25)
    for k in range(seats):
        xc = -w / 2 + arm + cw * (k + 0.5)
        g.blob(cm, (xc, 0.08, 0.45), (cw - 0.02, d - 0.3, 0.16), 0.2)
        g.blob(cm, (xc, -d / 2 + 0.28, 0.6), (cw - 0.04, 0.16, 0.4), 0.25)
    if rng.random() < 0.6:  # throw pillow
        g.blob(pal.get("fabric", 4), (-w / 2 + arm + 0.2, 0.0, 0.62), (0.38, 0.14, 0.36), 0.35)
    return g, (w, d, h)


def desk(pal, rng):
    g, (w, d, h) = table(pal, rng, round_top=False)
    mm = pal.get("dark", 1)
    mw = rng.uniform(0.45, 0.7)
    mh = mw * 0.6
    g.box(mm, (0, -d / 4, h + 0.01), (0.2, 0.15, 0.02))
    g.box(mm, (0, -d / 4 - 0.03, h + 0.02 + 0.12), (0.04, 0.02, 0.24))
    g.box(mm, (0, -d / 4, h + 0.1 + mh / 2), (mw, 0.03, mh))
    scr = pal.get("screen", 2)
    g.quad(scr, (mw / 2 - 0.015, -d / 4 + 0.0155, h + 0.1 + mh - 0.015), (-(mw - 0.03), 0, 0), (0, 0, -(mh - 0.03)))
    return g, (w, d, h + 0.1 + mh)


def plant(pal, rng):
    g = _Geo()
    pr = rng.uniform(0.12, 0.25)
    ph = rng.uniform(0.2, 0.45)
    pm = pal.get("plastic", 4) if rng.random() < 0.6 else pal.get("dark", 1)
    g.frustum(pm, (0, 0, 0), pr * 0.75, pr, ph, n=18, caps=(False, False))
    g.frustum(pal.get("soil", 1), (0, 0, ph - 0.03), pr * 0.97, pr * 0.97, 0.0, n=18, caps=(False, True))
    lm = pal.get("leaves", 2)
    height = rng.uniform(0.4, 1.3)
    g.frustum(pal.get("wood", 3), (0, 0, ph - 0.03), 0.012, 0.008, height, n=6, caps=(False, False))
    for _ in range(int(rng.integers(30, 80))):
        z = ph + rng.uniform(0.1, 1.0) * height
        a = rng.uniform(0, 2 * np.pi)
        L = rng.uniform(0.12, 0.35)
        base = (0.01 * np.cos(a), 0.01 * np.sin(a), z)
        g.leaf(lm, base, (np.cos(a), np.sin(a), rng.uniform(-0.2, 1.2)), L, L * rng.uniform(0.25, 0.5),
               (-np.sin(a), np.cos(a), rng.uniform(-0.3, 0.3)))
    spread = 0.35 + 0.2 * height
    return g, (max(2 * pr, spread * 1.6), max(2 * pr, spread * 1.6), ph + height * 1.15)


def floor_lamp(pal, rng):
    g = _Geo()
    mm = pal.get("metal", 2)
    h = rng.uniform(1.3, 1.7)
    g.frustum(mm, (0, 0, 0), 0.15, 0.14, 0.03, n=18)
    g.frustum(mm, (0, 0, 0.03), 0.012, 0.012, h - 0.2, n=8, caps=(False, False))
    sr = rng.uniform(0.15, 0.25)
    g.frustum(pal.get("shade", 1), (0, 0, h - 0.25), sr, sr * 0.7, 0.28, n=20, caps=(False, False))
    return g, (2 * sr, 2 * sr, h + 0.03)


def box_stack(pal, rng):
    g = _Geo()
    z = 0.0
    w0 = d0 = 0.0
    for _ in range(int(rng.integers(1, 4))):
        s = rng.uniform(0.25, 0.6, 3) * (1.0 if z == 0 else 0.8)
        gb = _Geo()
        gb.box(pal.get("box", 3), (0, 0, s[2] / 2), s, rng=rng)
        if rng.random() < 0.4:  # flaps / tape line on top
            gb.box(pal.get("plastic", 4), (0, 0, s[2] + 0.001), (s[0] * 0.95, 0.05, 0.002))
        g.extend(gb, _pose(rng.uniform(-0.3, 0.3), (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), z)))
        z += s[2]
        w0, d0 = max(w0, s[0]), max(d0, s[1])
    r = 1.2 * max(w0, d0)
    return g, (r, r, z)


def mattress(pal, rng):
    """Padded mats leaning against a wall (as in the EuRoC Vicon room)."""
    g = _Geo()
    w, h, t = rng.uniform(0.9, 1.8), rng.uniform(1.2, 2.0), rng.uniform(0.08, 0.2)
    tilt = rng.uniform(0.08, 0.2)
    gm = _Geo()
    gm.blob(pal.get("fabric", 3), (0, 0, h / 2), (w, t, h), 0.15, 20, 14)
    c, s = np.cos(tilt), np.sin(tilt)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]  # lean back toward -y (the wall)
    T[:3, 3] = (0, 0.0, t / 2 * s)  # lifted so the back bottom edge rests on the floor, not below it
    g.extend(gm, T)
    d = t + h * s
    g2 = _Geo()
    g2.extend(g, _pose(0, (0, d / 2 - t / 2, 0)))
    return g2, (w, d + 0.02, h)


def bin_basket(pal, rng):
    g = _Geo()
    r = rng.uniform(0.12, 0.2)
    h = rng.uniform(0.25, 0.5)
    g.frustum(pal.get("plastic", 4) if rng.random() < 0.6 else pal.get("metal", 2), (0, 0, 0), r * 0.8, r, h,
              n=20, caps=(True, False))
    return g, (2 * r, 2 * r, h)


def armchair(pal, rng):
    return sofa(pal, rng, seats=1)


def coffee_table(pal, rng):
    g = _Geo()
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.45, 0.7), rng.uniform(0.35, 0.48)
    top = pal.get("wood", 3) if rng.random() < 0.7 else pal.get("stone", 1)
    g.box(top, (0, 0, h - 0.02), (w, d, 0.04), rng=rng)
    _legs(g, top if rng.random() < 0.5 else pal.get("metal", 2), w, d, h - 0.04, 0.04, 0.03, rng.random() < 0.5, rng)
    if rng.random() < 0.5:  # lower shelf
        g.box(top, (0, 0, 0.1), (w - 0.1, d - 0.1, 0.02))
    _clutter(g, pal, rng, -w / 2, w / 2, -d / 2, d / 2, h, rng.poisson(2.0 * pal.clutter))
    return g, (w, d, h)


def pouf(pal, rng):
    g = _Geo()
    r, h = rng.uniform(0.2, 0.3), rng.uniform(0.3, 0.45)
    g.blob(pal.get("fabric", 4), (0, 0, h / 2), (2 * r, 2 * r, h), 0.4, 18, 10)
    return g, (2 * r, 2 * r, h)


WALL_ITEMS = {"bookshelf": (bookshelf, 3), "cabinet": (cabinet, 2), "wardrobe": (lambda p, r: cabinet(p, r, True), 1),
              "sofa": (sofa, 1.5), "desk": (desk, 1.5), "plant": (plant, 2), "floor_lamp": (floor_lamp, 1),
              "boxes": (box_stack, 1.5), "mattress": (mattress, 1), "bin": (bin_basket, 1)}
CENTRE_ITEMS = {"table": (table, 3), "coffee_table": (coffee_table, 1), "armchair": (armchair, 1),
                "chair": (chair, 2), "boxes": (box_stack, 1.5), "pouf": (pouf, 1), "plant": (plant, 1),
                "bin": (bin_basket, 0.5)}


# ============================================================================ room


class _Room:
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


def _footprint(T, w, d):
    c = np.array([[sx * w / 2, sy * d / 2, 0] for sx in (-1, 1) for sy in (-1, 1)]) @ T[:3, :3].T + T[:3, 3]
    return (c[:, 0].min(), c[:, 1].min(), c[:, 0].max(), c[:, 1].max())


def generate_scene(seed: int, config: SceneConfig = SceneConfig()) -> Scene:
    """A furnished room, deterministic from ``seed``."""
    rng = np.random.default_rng([int(seed), 7321])
    size = rng.uniform(config.room_size_min, config.room_size_max)
    lo = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    hi = np.array([size[0] / 2, size[1] / 2, size[2]])
    room = _Room(lo, hi)
    pal = _Palette(rng, config.photo_texture_share)
    pal.clutter = config.clutter
    geo = _Geo()
    objects = []

    # -- shell: floor, ceiling, walls (one may be an accent wall), baseboards
    wall_mat = pal.get("wall", 1)
    accent = int(rng.integers(4)) if rng.random() < 0.5 else -1
    accent_mat = pal.get("accent", 1) if accent >= 0 else wall_mat
    floor_mat, ceil_mat = pal.get("floor", 1), pal.get("ceiling", 1)
    H = size[2]
    geo.quad(floor_mat, (lo[0], lo[1], 0), (size[0], 0, 0), (0, size[1], 0))
    geo.quad(ceil_mat, (lo[0], lo[1], H), (0, size[1], 0), (size[0], 0, 0))
    base_mat = pal.get("white", 1) if rng.random() < 0.6 else pal.get("wood", 3)
    for k, T in enumerate(room.frames):
        L = room.length[k]
        gw = _Geo()
        gw.quad(accent_mat if k == accent else wall_mat, (0, 0, 0), (L, 0, 0), (0, 0, H))
        gw.box(base_mat, (L / 2, 0.008, 0.04), (L, 0.016, 0.08), skip=("-y", "-z"))
        geo.extend(gw, T)

    def wall_item(name, k, s, z, g_local):
        """Place a local geometry on wall k at along-wall s (its x centre) and height z."""
        T = room.frames[k] @ _pose(0, (s, 0, z))
        geo.extend(g_local, T)
        lo_, hi_ = g_local.bounds(T)
        if name not in ("switch", "socket"):  # too small to be a look-at target
            objects.append(("wall:" + name, lo_, hi_))
        llo, lhi = g_local.bounds()
        room.blocks.append((k, s + llo[0], s + lhi[0], z + llo[2], z + lhi[2]))

    n_shell = sum(len(t) for t in geo.tri)

    # -- door
    k = int(rng.integers(4))
    dw, dh = 0.9, min(2.05, H - 0.2)
    for _ in range(20):
        s = rng.uniform(0.6, room.length[k] - 0.6)
        if room.wall_free(k, s - dw / 2 - 0.1, s + dw / 2 + 0.1, 0, dh):
            gd = _Geo()
            fm = pal.get("white", 1) if rng.random() < 0.5 else pal.get("wood", 3)
            dm = pal.get("wood", 3) if rng.random() < 0.5 else pal.get("plastic", 4)
            gd.box(dm, (0, 0.02, dh / 2), (dw, 0.04, dh), rng=rng)
            for sx in (-1, 1):
                gd.box(fm, (sx * (dw / 2 + 0.035), 0.015, (dh + 0.07) / 2), (0.07, 0.03, dh + 0.07))
            gd.box(fm, (0, 0.015, dh + 0.035), (dw, 0.03, 0.07))
            hx = dw / 2 - 0.08
            mm = pal.get("metal", 2)
            gd.box(mm, (hx, 0.046, 1.0), (0.04, 0.012, 0.22))                  # lock plate
            gd.box(pal.get("dark", 1), (hx, 0.0525, 0.92), (0.01, 0.002, 0.02))  # keyhole
            gd.box(mm, (hx, 0.055, 1.0), (0.03, 0.03, 0.06))
            gd.box(mm, (hx - 0.05, 0.08, 1.0), (0.12, 0.02, 0.02))
            for hz in (0.25, dh - 0.3):                                            # hinges
                gd.box(mm, (-dw / 2 + 0.005, 0.042, hz), (0.02, 0.008, 0.1))
            style = rng.integers(3)  # flush, two or four raised panels
            if style:
                cols = 1 if style == 1 else 2
                pw_, ph_ = (dw - 0.12 * (cols + 1)) / cols, (dh - 0.45) / 2
                for c in range(cols):
                    for zc in (0.15 + ph_ / 2, dh - 0.15 - ph_ / 2):
                        gd.box(dm, (-dw / 2 + 0.12 + pw_ / 2 + c * (pw_ + 0.12), 0.044, zc), (pw_, 0.008, ph_ - 0.1),
                               skip=("-y",), rng=rng)
            if rng.random() < 0.35:  # a sign or poster on the door
                sw_ = rng.uniform(0.15, 0.45)
                smat, sh_ = M.picture(rng, sw_)
                sh_ = min(sh_, 0.6)
                gd.quad(pal.add(smat), (sw_ / 2, 0.049, 1.45 + sh_), (-sw_, 0, 0), (0, 0, -sh_))
            wall_item("door", k, s, 0, gd)
            T = room.frames[k]
            room.rects.append(_footprint(T @ _pose(0, (s, 0.5, 0)), dw + 0.2, 1.0))  # swing area
            # light switch beside the handle, coat hooks (sometimes with a jacket) on the other side
            if room.wall_free(k, s + dw / 2 + 0.1, s + dw / 2 + 0.26, 1.0, 1.15, pad=0.0):
                wall_item("switch", k, s + dw / 2 + 0.18, 1.0, _wall_fixture(pal, rng, "switch"))
            if rng.random() < 0.5:
                hw = rng.uniform(0.4, 0.8)
                hs = s - dw / 2 - 0.15 - hw / 2
                if room.wall_free(k, hs - hw / 2, hs + hw / 2, 1.0, 1.8):
                    wall_item("hooks", k, hs, 1.6, _coat_hooks(pal, rng, hw))
            break

    # -- windows (bright panes that saturate), sometimes a radiator below
    for _ in range(int(rng.integers(config.num_windows[0], config.num_windows[1] + 1))):
        k = int(rng.integers(4))
        ww, wh = rng.uniform(0.8, 1.6), rng.uniform(0.9, 1.4)
        sill = rng.uniform(0.8, 1.0)
        wh = min(wh, H - sill - 0.2)
        for _try in range(20):
            s = rng.uniform(ww / 2 + 0.1, room.length[k] - ww / 2 - 0.1)
            if room.wall_free(k, s - ww / 2, s + ww / 2, sill - 0.1, sill + wh):
                gw = _Geo()
                gw.quad(pal.get("window", 1), (-ww / 2, 0.003, sill), (ww, 0, 0), (0, 0, wh))
                fm = pal.get("white", 1)
                ft = 0.05
                for sx in (-1, 1):
                    gw.box(fm, (sx * (ww / 2 - ft / 2), 0.025, sill + wh / 2), (ft, 0.05, wh))
                for zz in (sill + ft / 2, sill + wh - ft / 2):
                    gw.box(fm, (0, 0.025, zz), (ww, 0.05, ft))
                gw.box(fm, (0, 0.025, sill + wh / 2), (0.035, 0.05, wh))  # mullion
                if rng.random() < 0.5:
                    gw.box(fm, (0, 0.025, sill + wh * rng.uniform(0.55, 0.7)), (ww, 0.05, 0.035))
                if rng.random() < 0.4:  # venetian blinds, partly raised
                    bm = pal.get("white", 1) if rng.random() < 0.6 else pal.get("metal", 2)
                    low = sill + wh * rng.uniform(0.0, 0.6)
                    z_s = sill + wh - 0.03
                    while z_s > low:
                        gw.add(_box_tris_tilted((0.0, 0.06, z_s), ww - 0.12, 0.05, 0.002,
                                                rng.uniform(0.2, 0.9)), None, bm)
                        z_s -= 0.05  # 50 mm office slats
                    gw.box(bm, (0, 0.08, sill + wh - 0.01), (ww - 0.1, 0.04, 0.03))
                gw.box(pal.get("white", 1) if rng.random() < 0.5 else pal.get("stone", 1),
                       (0, 0.08, sill - 0.015), (ww + 0.1, 0.16, 0.03))
                if rng.random() < 0.6 and sill > 0.75:  # radiator with fins
                    rm = pal.get("white", 1)
                    rw = min(ww, rng.uniform(0.6, 1.2))
                    nf = int(rw / 0.05)
                    for f in range(nf):
                        gw.box(rm, (-rw / 2 + (f + 0.5) * rw / nf, 0.07, 0.4), (0.025, 0.06, 0.55), skip=("-y",))
                    gw.box(rm, (0, 0.07, 0.69), (rw, 0.06, 0.02))
                if rng.random() < 0.5:  # curtains on both sides
                    cm = pal.get("fabric", 4)
                    for sx in (-1, 1):
                        gw.extend(_curtain(cm, rng, 0.4, sill + wh + 0.15), _pose(0, (sx * (ww / 2 + 0.2) - 0.2, 0.08, 0)))
                wall_item("window", k, s, 0, gw)
                break

    # -- furniture: along walls and in the room
    n_wall = int(round(config.num_objects * rng.uniform(0.45, 0.65)))
    centre_c = lo[:2] + size[:2] * rng.uniform(0.35, 0.65, 2)
    fz = config.free_zone_radius
    free_zone = (centre_c[0] - fz, centre_c[1] - fz, centre_c[0] + fz, centre_c[1] + fz)
    placed = 0
    names_w, weights_w = zip(*[(k, v[1]) for k, v in WALL_ITEMS.items()])
    names_c, weights_c = zip(*[(k, v[1]) for k, v in CENTRE_ITEMS.items()])
    pw = np.array(weights_w) / sum(weights_w)
    pc = np.array(weights_c) / sum(weights_c)
    attempts = 0
    low_items = []  # (wall, along-wall centre, width, height) of low furniture against a wall
    while placed < config.num_objects and attempts < 4 * config.num_objects:
        attempts += 1
        on_wall = placed < n_wall
        name = str(rng.choice(names_w if on_wall else names_c, p=pw if on_wall else pc))
        builder = (WALL_ITEMS if on_wall else CENTRE_ITEMS)[name][0]
        g, (w, d, h) = builder(pal, rng)
        T = None
        for _try in range(25):
            if on_wall:
                k = int(rng.integers(4))
                s = rng.uniform(w / 2 + 0.05, room.length[k] - w / 2 - 0.05)
                if not room.wall_free(k, s - w / 2, s + w / 2, 0, h):
                    continue
                Tc = room.frames[k] @ _pose(0, (s, d / 2 + 0.02 + 0.04 * rng.random(), 0))
                rect = _footprint(Tc, w, d)
                if room.floor_free(rect, 0.03):
                    T = Tc
                    room.blocks.append((k, s - w / 2, s + w / 2, 0, h))
                    if h < 1.25:
                        low_items.append((k, s, w, h))
                    break
            else:
                xy = rng.uniform(lo[:2] + 0.4, hi[:2] - 0.4)
                yaw = rng.uniform(0, 2 * np.pi) if rng.random() < 0.4 else rng.integers(4) * np.pi / 2 + rng.normal(0, 0.05)
                Tc = _pose(yaw, (xy[0], xy[1], 0))
                rect = _footprint(Tc, w, d)
                if room.floor_free(rect, 0.25) and not _overlap(rect, free_zone):
                    T = Tc
                    break
        if T is None:
            continue
        room.rects.append(rect)
        geo.extend(g, T)
        blo, bhi = g.bounds(T)
        objects.append((name, blo, bhi))
        placed += 1
        if name == "table" and not on_wall:  # chairs around the table count as objects
            table_rect = room.rects.pop()
            _, thi = g.bounds()
            for side in rng.permutation(4)[: int(rng.integers(1, 5))]:
                if placed >= config.num_objects:
                    break
                gc, (cw, cd, ch) = chair(pal, rng)
                off = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]][side], float)
                dist = (thi[1] if side % 2 == 0 else thi[0]) + cd * rng.uniform(0.0, 0.5)
                lp = off * dist
                yaw_c = np.arctan2(off[0], -off[1])  # the chair's front (+y) faces the table
                Tchair = T @ _pose(yaw_c + rng.normal(0, 0.15), (lp[0], lp[1], 0))
                r = _footprint(Tchair, cw, cd)
                if room.floor_free(r, 0.02) and not _overlap(r, free_zone):
                    room.rects.append(r)
                    geo.extend(gc, Tchair)
                    clo, chi = gc.bounds(Tchair)
                    objects.append(("chair", clo, chi))
                    placed += 1
            room.rects.append(table_rect)

    # -- rug under the free zone or the table
    if rng.random() < 0.6:
        rw, rd = rng.uniform(1.2, 2.5), rng.uniform(0.8, 1.8)
        gr = _Geo()
        gr.box(pal.get("rug", 1), (0, 0, 0.005), (rw, rd, 0.01), skip=("-z",), rng=rng)
        Tr = _pose(rng.normal(0, 0.1) + rng.integers(2) * np.pi / 2, (centre_c[0], centre_c[1], 0))
        r = _footprint(Tr, rw, rd)
        if r[0] > lo[0] and r[1] > lo[1] and r[2] < hi[0] and r[3] < hi[1]:
            geo.extend(gr, Tr)

    # -- small things on the floor (bags, shoes, balls, books, boxes, bottles)
    for _ in range(int(rng.poisson(6 * config.clutter))):
        gf = _Geo()
        ext = _floor_thing(gf, pal, rng)
        for _try in range(10):
            xy = rng.uniform(lo[:2] + ext, hi[:2] - ext)
            Tf = _pose(rng.uniform(0, 2 * np.pi), (xy[0], xy[1], 0))
            r = _footprint(Tf, 2 * ext, 2 * ext)
            if room.floor_free(r, 0.02):
                room.rects.append(r)
                geo.extend(gf, Tf)
                break

    def wall_spot(width, height, z_range, tries=12):
        """(wall, along-wall centre, bottom z) for a wall item, or None: half the time above a
        low piece of furniture against a wall (pictures over sofas, shelves over desks)."""
        for _try in range(tries):
            if low_items and rng.random() < 0.5:
                k, s0, w0, h0 = low_items[int(rng.integers(len(low_items)))]
                s = s0 + rng.uniform(-0.5, 0.5) * max(w0 - width, 0.0)
                z = h0 + rng.uniform(0.15, 0.45)
                if z + height > H - 0.15:
                    continue
            else:
                k = int(rng.integers(4))
                s = rng.uniform(width / 2 + 0.1, max(width / 2 + 0.11, room.length[k] - width / 2 - 0.1))
                z = rng.uniform(*z_range)
            if room.wall_free(k, s - width / 2, s + width / 2, z - 0.05, z + height + 0.05):
                return k, s, z
        return None

    # -- wall shelves with books and ornaments, cork boards with pinned sheets
    for _ in range(int(rng.integers(1, 4))):
        sw, sd = rng.uniform(0.6, 1.4), rng.uniform(0.18, 0.3)
        spot = wall_spot(sw, 0.3, (1.2, max(1.21, min(1.9, H - 0.5))))
        if spot is not None:
            gs = _Geo()
            m = pal.get("wood", 3) if rng.random() < 0.6 else pal.get("white", 1)
            gs.box(m, (0, sd / 2, 0.01), (sw, sd, 0.02), rng=rng)
            for sx in (-1, 1):
                gs.box(pal.get("metal", 2), (sx * sw * 0.35, 0.05, -0.05), (0.02, 0.1, 0.1))
            _fill_shelf(gs, pal, rng, -sw / 2, sw / 2, 0.0, sd, 0.02, 0.33)
            wall_item("shelf", spot[0], spot[1], spot[2], gs)
    if rng.random() < 0.6:
        bw, bh = rng.uniform(0.6, 1.2), rng.uniform(0.5, 0.9)
        spot = wall_spot(bw, bh, (0.9, 1.3))
        if spot is not None:
            gb = _Geo()
            cork = pal.add(M.cardboard(rng)) if rng.random() < 0.5 else pal.get("white", 1)
            gb.box(pal.get("wood", 3), (0, 0.01, bh / 2), (bw + 0.04, 0.02, bh + 0.04), skip=("-y",))
            gb.quad(cork, (bw / 2, 0.0205, bh), (-bw, 0, 0), (0, 0, -bh))
            for _ in range(int(rng.integers(3, 9))):
                pw_ = rng.uniform(0.1, 0.25)
                ph_ = pw_ * rng.uniform(0.7, 1.45)
                px, pz = rng.uniform(-bw / 2 + pw_ / 2, bw / 2 - pw_ / 2), rng.uniform(ph_, bh)
                pm = _paper(pal, rng, pw_) if rng.random() < 0.6 else pal.get("plastic", 5)
                gb.quad(pm, (px + pw_ / 2, 0.021 + rng.uniform(0, 0.002), pz), (-pw_, 0, 0), (0, 0, -ph_))
            wall_item("board", spot[0], spot[1], spot[2], gb)

    # -- wall decorations: pictures, a checkerboard, switches and sockets
    n_pic = int(rng.integers(config.num_pictures[0], config.num_pictures[1] + 1))
    for i in range(n_pic + 6):
        k = int(rng.integers(4))
        kind = "picture" if i < n_pic else ("checker" if i == n_pic and rng.random() < 0.3 else "switch")
        if kind == "picture":
            pw_ = rng.uniform(0.3, 1.1)
            mat, ph_ = M.picture(rng, pw_)
            ph_ = min(ph_, 1.2)
            mat_id = pal.add(mat)
            z = rng.uniform(1.1, max(1.15, min(1.8, H - ph_ - 0.25)))
        elif kind == "checker":
            pw_ = ph_ = rng.uniform(0.3, 0.6)
            mat_id = pal.get("checker", 1)
            pal.materials[mat_id].texel_m = pw_ / pal.materials[mat_id].levels[0].shape[1]
            z = rng.uniform(0.9, 1.5)
        else:
            pw_, ph_ = 0.16, 0.08  # room for a double plate
            mat_id = pal.get("white", 1)
            z = rng.choice([0.3, 1.05])
            kind = "switch" if z > 1 else "socket"
        z0 = z
        for _try in range(15):
            if kind == "picture":  # over furniture half the time
                spot = wall_spot(pw_, ph_, (z0, z0), tries=1)
                if spot is None:
                    continue
                k, s, z = spot
            else:
                s = rng.uniform(pw_ / 2 + 0.1, room.length[k] - pw_ / 2 - 0.1)
            if room.wall_free(k, s - pw_ / 2, s + pw_ / 2, z - 0.05, z + ph_ + 0.05):
                if kind in ("switch", "socket"):
                    wall_item(kind, k, s, z, _wall_fixture(pal, rng, kind))
                    break
                gp = _Geo()
                ft = 0.0 if kind != "picture" or rng.random() < 0.3 else rng.uniform(0.015, 0.05)
                depth = 0.01 if kind == "switch" else 0.02
                if ft > 0:
                    frame = pal.get("dark", 1) if rng.random() < 0.5 else pal.get("wood", 3)
                    gp.box(frame, (0, depth / 2, ph_ / 2), (pw_ + 2 * ft, depth, ph_ + 2 * ft), skip=("-y",))
                    gp.quad(mat_id, (pw_ / 2, depth + 0.002, ph_), (-pw_, 0, 0), (0, 0, -ph_))
                else:
                    gp.box(pal.get("white", 1) if kind != "switch" else mat_id, (0, depth / 2, ph_ / 2),
                           (pw_, depth, ph_), skip=("-y",))
                    if kind != "switch":
                        gp.quad(mat_id, (pw_ / 2, depth + 0.001, ph_), (-pw_, 0, 0), (0, 0, -ph_))
                wall_item(kind, k, s, z, gp)
                break

    # -- ceiling lights: pendants or flush fixtures; each carries a point light
    light_pos, light_rgb = [], []
    for i in range(config.num_lights):
        for _try in range(30):
            xy = rng.uniform(lo[:2] + 0.5, hi[:2] - 0.5)
            if all(np.hypot(*(xy - p[:2])) > 1.0 for p in light_pos):
                break
        gl = _Geo()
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
        geo.extend(gl, _pose(0, (xy[0], xy[1], 0)))
        temp = rng.uniform(0, 1)  # warm .. cool white
        rgb = np.array([1.0, 0.86 + 0.12 * temp, 0.68 + 0.3 * temp])
        light_pos.append(p)
        light_rgb.append(rgb * rng.uniform(2.0, 5.0))
    light_pos, light_rgb = np.array(light_pos).reshape(-1, 3), np.array(light_rgb).reshape(-1, 3)
    mean_rgb = light_rgb.mean(0) if len(light_rgb) else np.ones(3)
    ambient = mean_rgb * max(1, len(light_rgb)) / H ** 2 * rng.uniform(0.15, 0.3)

    corners, uvs, mats = geo.arrays()
    return Scene(seed=int(seed), room_min=lo, room_max=hi, corners=corners.astype(np.float32),
                 uvs=uvs.astype(np.float32), tri_material=mats.astype(np.int32), materials=pal.materials,
                 light_pos=light_pos, light_rgb=light_rgb, ambient_rgb=ambient, objects=objects, config=config,
                 num_shell_triangles=int(n_shell))


def _wall_fixture(pal, rng, kind: str) -> _Geo:
    """A light switch or power socket on a wall plate (local: x along the wall, y out, z up,
    bottom edge at z = 0); single or double."""
    g = _Geo()
    n = 2 if rng.random() < 0.35 else 1
    plate = pal.get("white", 1) if rng.random() < 0.8 else pal.get("metal", 2)
    w = 0.08 * n - 0.005 * (n - 1)
    g.box(plate, (0, 0.005, 0.04), (w, 0.01, 0.08), skip=("-y",))
    hole = pal.get("dark", 1)
    for j in range(n):
        x = (j - (n - 1) / 2) * 0.075
        if kind == "switch":
            g.box(plate, (x, 0.013, 0.04), (0.03, 0.006, 0.045), skip=("-y",))
            g.box(hole, (x, 0.0165, 0.052), (0.012, 0.001, 0.003))
        else:
            for sx in (-1, 1):
                g.box(hole, (x + sx * 0.01, 0.0105, 0.04), (0.008, 0.001, 0.008))
    return g


def _coat_hooks(pal, rng, width: float) -> _Geo:
    """A board with hooks; some carry a jacket or bag (local: bottom of the board at z = 0)."""
    g = _Geo()
    g.box(pal.get("wood", 3) if rng.random() < 0.6 else pal.get("white", 1), (0, 0.01, 0.05),
          (width, 0.02, 0.1), skip=("-y",), rng=rng)
    n = max(2, int(width / 0.15))
    mm = pal.get("metal", 2)
    for j in range(n):
        x = -width / 2 + (j + 0.5) * width / n
        g.box(mm, (x, 0.045, 0.04), (0.015, 0.05, 0.015))
        if rng.random() < 0.45:
            hh = rng.uniform(0.35, 0.8)
            g.blob(pal.get("fabric", 4), (x, 0.09, 0.05 - hh / 2), (rng.uniform(0.25, 0.45), 0.12, hh), 0.45, 12, 8)
    return g


def _floor_thing(g, pal, rng) -> float:
    """One small object on the floor at the origin; returns its footprint half-size (m)."""
    kind = rng.integers(6)
    if kind == 0:  # bag / backpack
        s = rng.uniform([0.25, 0.12, 0.3], [0.45, 0.25, 0.5])
        g.blob(pal.get("fabric", 4), (0, 0, s[2] / 2), s, 0.5, 14, 8)
        return float(max(s[:2]) / 2)
    if kind == 1:  # pair of shoes
        m = pal.get("dark", 1) if rng.random() < 0.5 else pal.get("plastic", 5)
        for sx in (-1, 1):
            g.blob(m, (sx * 0.06, 0, 0.04), (0.1, 0.28, 0.08), 0.5, 10, 6)
        return 0.16
    if kind == 2:  # ball
        r = rng.uniform(0.08, 0.15)
        g.blob(pal.get("plastic", 5), (0, 0, r), (2 * r,) * 3, 1.0, 16, 10)
        return float(r)
    if kind == 3:  # stack of books or magazines
        z = 0.0
        for _ in range(int(rng.integers(2, 7))):
            s = (rng.uniform(0.18, 0.3), rng.uniform(0.13, 0.22), rng.uniform(0.01, 0.04))
            gb = _Geo()
            gb.box(pal.get("plastic", 5) if rng.random() < 0.6 else pal.get("books", 2), (0, 0, s[2] / 2), s, rng=rng)
            g.extend(gb, _pose(rng.normal(0, 0.2), (0, 0, z)))
            z += s[2]
        return 0.18
    if kind == 4:  # small box or crate
        s = rng.uniform(0.15, 0.4, 3)
        g.box(pal.get("box", 3) if rng.random() < 0.6 else pal.get("plastic", 5), (0, 0, s[2] / 2), s, rng=rng)
        return float(max(s[:2]) / 2 * 1.42)
    for k in range(int(rng.integers(1, 4))):  # bottles
        r = rng.uniform(0.03, 0.05)
        m = pal.get("plastic", 5)
        hb = rng.uniform(0.2, 0.3)
        g.frustum(m, (k * 0.1, 0, 0), r, r, hb, n=12)
        g.frustum(m, (k * 0.1, 0, hb), r, 0.012, 0.06, n=10, caps=(False, False))
    return 0.2


def _overlap(a, b) -> bool:
    return a[0] < b[2] and a[2] > b[0] and a[1] < b[3] and a[3] > b[1]


def _curtain(mat, rng, width, height, n=16):
    """A folded curtain hanging from ``height`` down to the floor (local x across, y out)."""
    g = _Geo()
    xs = np.linspace(0, width, n + 1)
    ys = 0.03 * np.sin(xs / width * np.pi * rng.uniform(4, 8))
    for i in range(n):
        p0 = np.array([xs[i], ys[i], 0.02])
        p1 = np.array([xs[i + 1], ys[i + 1], 0.02])
        g.quad(mat, p0, p1 - p0, (0, 0, height - 0.02), uv_offset=(xs[i], 0))
    return g


# ============================================================================ poses


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 ``world_T_cam`` (OpenCV camera: x right, y down, z forward) at ``eye`` looking at
    ``target``, with the image's up direction as close to ``up`` as possible."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight along up: pick any right vector
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def sample_view(scene: Scene, rng: np.random.Generator, margin: float = 0.3,
                height=(0.8, 1.8), min_distance: float = 1.0, pitch_deg=(-50.0, 20.0),
                roll_std: float = 0.05, min_object_share: float = 0.35, tries: int = 20) -> np.ndarray:
    """A random ``world_T_cam`` as a person or drone would hold a camera: a free-space eye
    (``height`` range in metres) looking at a random object (sometimes a random room point)
    at least ``min_distance`` away, pitch limited to ``pitch_deg``, small roll.

    Views where furniture and wall items cover less than ``min_object_share`` of a coarse
    65-degree view (the rest being bare floor, walls, ceiling) are redrawn up to ``tries``
    times; the best one is returned."""
    best, best_share = None, -1.0
    for _ in range(tries):
        T = _draw_view(scene, rng, margin, height, min_distance, pitch_deg, roll_std)
        share = _object_share(scene, T)
        if share > best_share:
            best, best_share = T, share
        if share >= min_object_share:
            break
    return best


def _draw_view(scene, rng, margin, height, min_distance, pitch_deg, roll_std):
    eye = 0.5 * (scene.room_min + scene.room_max)
    for _ in range(200):
        cand = rng.uniform(scene.room_min, scene.room_max)
        cand[2] = rng.uniform(*height)
        if scene.free_space(cand[None], margin)[0]:
            eye = cand
            break
    bounds = scene.objects_bounds()
    target = eye + np.array([1.0, 0.0, 0.0])
    for _ in range(50):
        if bounds and rng.random() < 0.95:
            lo, hi = bounds[int(rng.integers(len(bounds)))]
            cand = rng.uniform(lo, hi)
        else:
            cand = rng.uniform(scene.room_min, scene.room_max)
        if np.linalg.norm(cand - eye) > min_distance:
            target = cand
            break
    d = target - eye
    horiz = max(np.hypot(d[0], d[1]), 1e-6)
    pitch = np.clip(np.degrees(np.arctan2(d[2], horiz)), *pitch_deg)
    target = eye + np.array([d[0] / horiz, d[1] / horiz, np.tan(np.radians(pitch))])
    T = look_at(eye, target)
    roll = rng.normal(0, roll_std)
    c, s = np.cos(roll), np.sin(roll)
    T[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return T


def _object_share(scene: Scene, world_T_cam: np.ndarray, w: int = 32, h: int = 24) -> float:
    """Share of a coarse 65-degree view's rays that hit something other than the room's shell."""
    T = np.asarray(world_T_cam, np.float64)
    return float(scene.object_share(T[:3, 3], T[:3, 3] + T[:3, 2], w=w, h=h)[0])
