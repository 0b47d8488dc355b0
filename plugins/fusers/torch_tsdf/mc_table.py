"""The marching-cubes triangle table, generated rather than typed in.

Corner ``c`` (0..7) of a cube sits at offset ``(c & 1, c >> 1 & 1, c >> 2 & 1)``; edge ``e``
(0..11) joins corners ``EDGES[e] = (c0, c1)`` along axis ``EDGE_AXIS[e]``. A corner is
"inside" when its TSDF is negative.

For each of the 256 inside/outside patterns, the cut edges on every cube face are joined
into segments (a face with four cut edges keeps its two inside corners apart, a rule that
depends only on the face, so neighbouring cubes agree and the surface is closed). The
segments chain into loops around the cube, which are fanned into triangles. Segments are
oriented so that every triangle's normal (right-handed) points from inside to outside,
i.e. towards positive TSDF (free space).
"""
from __future__ import annotations

import functools

import numpy as np

CORNERS = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], dtype=np.int64)
EDGES = np.array([(c, c | (1 << a)) for a in range(3) for c in range(8) if not c & (1 << a)], dtype=np.int64)
EDGE_AXIS = np.array([a for a in range(3) for c in range(8) if not c & (1 << a)], dtype=np.int64)


def _faces() -> list[tuple[np.ndarray, list[int], list[int]]]:
    """(outward normal, corners, edges) of the six cube faces."""
    faces = []
    for axis in range(3):
        for side in (0, 1):
            normal = np.zeros(3)
            normal[axis] = 2 * side - 1
            corners = [c for c in range(8) if CORNERS[c, axis] == side]
            edges = [e for e in range(12) if EDGE_AXIS[e] != axis and CORNERS[EDGES[e, 0], axis] == side]
            faces.append((normal, corners, edges))
    return faces


def _edge_point(e: int) -> np.ndarray:
    p = CORNERS[EDGES[e, 0]].astype(np.float64)
    p[EDGE_AXIS[e]] += 0.5
    return p


def _oriented(p: int, q: int, corner: int, inside: bool, normal: np.ndarray) -> tuple[int, int]:
    """Order the segment p-q so that the ``corner`` it cuts off lies on the side that
    makes the loop's triangles face from inside to outside."""
    a, b = _edge_point(p), _edge_point(q)
    side = float(np.dot(np.cross(b - a, CORNERS[corner] - a), normal))
    return (p, q) if (side < 0) == inside else (q, p)


def _triangles(pattern: int) -> list[tuple[int, int, int]]:
    inside = [(pattern >> c) & 1 == 1 for c in range(8)]
    cut = [inside[EDGES[e, 0]] != inside[EDGES[e, 1]] for e in range(12)]
    nxt: dict[int, int] = {}
    for normal, corners, edges in _faces():
        cut_edges = [e for e in edges if cut[e]]
        if len(cut_edges) == 2:
            corner = next(c for c in corners if inside[c])
            p, q = _oriented(cut_edges[0], cut_edges[1], corner, True, normal)
            nxt[p] = q
        elif len(cut_edges) == 4:
            for corner in (c for c in corners if inside[c]):
                p, q = [e for e in cut_edges if corner in EDGES[e]]
                p, q = _oriented(p, q, corner, True, normal)
                nxt[p] = q
    if sorted(nxt) != [e for e in range(12) if cut[e]] or sorted(nxt.values()) != sorted(nxt):
        raise AssertionError(f"pattern {pattern}: cut edges do not form closed loops")
    tris, todo = [], set(nxt)
    while todo:
        start = min(todo)
        loop, e = [], start
        while True:
            loop.append(e)
            todo.discard(e)
            e = nxt[e]
            if e == start:
                break
        tris.extend((loop[0], loop[i], loop[i + 1]) for i in range(1, len(loop) - 1))
    return tris


@functools.lru_cache(maxsize=None)
def triangle_table() -> tuple[np.ndarray, np.ndarray]:
    """``(table (256, 3 * T) int64 edge ids padded with -1, counts (256,) triangles)``."""
    per_pattern = [_triangles(p) for p in range(256)]
    most = max(len(t) for t in per_pattern)
    table = np.full((256, 3 * most), -1, dtype=np.int64)
    counts = np.zeros(256, dtype=np.int64)
    for p, tris in enumerate(per_pattern):
        flat = [e for tri in tris for e in tri]
        table[p, :len(flat)] = flat
        counts[p] = len(tris)
    return table, counts
