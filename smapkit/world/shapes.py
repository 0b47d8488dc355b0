"""Triangle soups under construction: :class:`Geo` and its primitives (box, quad, frustum,
superellipsoid blob, leaf), in local coordinates placed with 4x4 transforms.

Texture coordinates are metres per corner; each triangle carries one material index (into
the scene's :class:`~smapkit.world.palette.Palette`).
"""
from __future__ import annotations

import numpy as np

_E = np.eye(3)


class Geo:
    """Triangle soup under construction: corners (n, 3, 3), uvs (n, 3, 2) metres, material (n,)."""

    def __init__(self):
        self.tri, self.uv, self.mat = [], [], []

    def add(self, tri, uv, mat: int, T: np.ndarray | None = None, uv_offset=(0.0, 0.0)):
        tri = np.asarray(tri, np.float64).reshape(-1, 3, 3)
        uv = planar_uv(tri) if uv is None else np.asarray(uv, np.float64).reshape(-1, 3, 2)
        if T is not None:
            tri = tri @ T[:3, :3].T + T[:3, 3]
        self.tri.append(tri)
        self.uv.append(uv + np.asarray(uv_offset))
        self.mat.append(np.full(tri.shape[0], mat, np.int32))

    def extend(self, other: "Geo", T: np.ndarray):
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
        self.add(tris, planar_uv(tris), mat)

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


def planar_uv(tris: np.ndarray) -> np.ndarray:
    """Per-triangle planar projection along the dominant normal axis -> (n, 3, 2) uv."""
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    k = np.argmax(np.abs(n), axis=1)
    keep = np.array([[1, 2], [2, 0], [0, 1]])[k]
    return np.take_along_axis(tris, keep[:, None, :].repeat(3, 1), axis=2)


def yaw_pose(yaw: float, t) -> np.ndarray:
    """4x4 transform: rotation by ``yaw`` (radians) about z, then translation ``t``."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def tilted_panel(hinge, w, d, t, angle):
    """Triangle corners (n, 3, 3) of a thin panel (laptop lid, blind slat) hinged at ``hinge``
    along x, rotated by ``angle`` about x."""
    g = Geo()
    g.box(0, (0, d / 2, t / 2), (w, d, t))
    tri, uv, _ = g.arrays()
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return tri @ R.T + np.asarray(hinge)
