"""``completer=interp`` and ``completer=none``: depth priors without a network.

``interp`` is the "plain interpolation of sparse points" baseline: a Delaunay triangulation
of the valid sparse pixels, linear interpolation of **inverse** depth inside its convex hull
(exact for any plane, since 1/z is affine in the pixel coordinates of a plane), and the
nearest sparse point's depth outside it (``outside="nearest"``) or 0 (``outside="zero"``).
Fewer than 3 points, or collinear ones, leave only the nearest-point fill.

``none`` returns an all-zero prior: 0 means "no prior" everywhere, so an MVS network that
uses a prior must treat a zero pixel as missing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import DepthCompleter, PluginSpec
from smapkit.core.types import DepthPrior, PinholeCamera

_OUTSIDE = ("nearest", "zero")


@dataclass
class InterpolationCompleterConfig:
    """Plain interpolation of the sparse depth (no learning)."""

    outside: str = "nearest"
    """Fill outside the points' convex hull: "nearest" (nearest point's depth) or "zero"."""


class InterpolationCompleter(DepthCompleter):
    """Linear interpolation of inverse depth over a Delaunay triangulation of sparse points."""
    concurrent = True   # no state changes per call (pipeline.depth_workers)

    def __init__(self, config: InterpolationCompleterConfig | None = None) -> None:
        self.config = config or InterpolationCompleterConfig()
        if self.config.outside not in _OUTSIDE:
            raise SmapkitError(f"completer=interp: outside={self.config.outside!r} is not one of "
                               f"{', '.join(_OUTSIDE)}")

    def complete(self, image: np.ndarray, sparse_depth: np.ndarray,
                 camera: PinholeCamera) -> DepthPrior:
        """``sparse_depth`` HxW float32 (0 = none) -> DepthPrior with HxW float32 depth."""
        return DepthPrior(interpolate_depth(sparse_depth, self.config.outside))


def interpolate_depth(sparse_depth: np.ndarray, outside: str = "nearest") -> np.ndarray:
    """Densify HxW sparse depth (0 / non-finite = none) into HxW float32 metres.

    All zeros when there is no valid point.
    """
    from scipy.spatial import cKDTree

    sparse = np.asarray(sparse_depth, np.float64)
    h, w = sparse.shape
    valid = np.isfinite(sparse) & (sparse > 0)
    v, u = np.nonzero(valid)
    if u.size == 0:
        return np.zeros((h, w), np.float32)
    points = np.stack([u, v], axis=1).astype(np.float64)
    inv_depth = 1.0 / sparse[v, u]
    dense = 1.0 / _linear_in_triangles(points, inv_depth, h, w)
    missing = ~np.isfinite(dense)
    if outside == "nearest" and missing.any():
        miss_v, miss_u = np.nonzero(missing)
        _, nearest = cKDTree(points).query(np.stack([miss_u, miss_v], axis=1).astype(np.float64))
        dense[miss_v, miss_u] = 1.0 / inv_depth[nearest]
    dense[~np.isfinite(dense)] = 0.0
    return dense.astype(np.float32)


def _linear_in_triangles(points: np.ndarray, values: np.ndarray, h: int, w: int) -> np.ndarray:
    """Piecewise-linear interpolation of ``values`` (N,) given at integer pixel ``points``
    (N, 2) (u, v) over their Delaunay triangles, on an HxW float64 grid (NaN outside).

    OpenCV rasterises the triangle index of every pixel (``Delaunay.find_simplex`` per pixel
    is ~100x slower); each pixel then takes its triangle's barycentric blend.
    """
    import cv2
    from scipy.spatial import Delaunay, QhullError

    out = np.full((h, w), np.nan)
    if points.shape[0] < 3:
        return out
    try:
        tri = Delaunay(points)
    except QhullError:  # collinear or duplicate points: no triangulation
        return out
    owner = np.full((h, w), -1, np.int32)
    corners = np.round(points).astype(np.int32)[tri.simplices]  # (T, 3, 2)
    for index, triangle in enumerate(corners):
        cv2.fillConvexPoly(owner, triangle, int(index))
    v, u = np.nonzero(owner >= 0)
    uv = (u.astype(np.float64), v.astype(np.float64))
    simplex = owner[v, u].astype(np.int64)
    coeffs = _barycentric_coefficients(tri)
    # Rasterisation may hand a pixel on an edge to the neighbouring triangle: walk across the
    # edge facing the most negative barycentric coordinate (-1 = left the hull).
    eps = 1e-9
    bary = _barycentric(coeffs, simplex, *uv)
    wrong = np.flatnonzero(bary.min(axis=1) < -eps)
    for _ in range(4):
        if wrong.size == 0:
            break
        simplex[wrong] = tri.neighbors[simplex[wrong], bary[wrong].argmin(axis=1)]
        wrong = wrong[simplex[wrong] >= 0]
        bary[wrong] = _barycentric(coeffs, simplex[wrong], uv[0][wrong], uv[1][wrong])
        wrong = wrong[bary[wrong].min(axis=1) < -eps]
    good = simplex >= 0
    good[wrong] = False
    corner_values = values[tri.simplices[simplex[good]]]                   # (M, 3)
    out[v[good], u[good]] = np.einsum("mk,mk->m", bary[good], corner_values)
    return out


def _barycentric_coefficients(tri) -> tuple[np.ndarray, ...]:
    """Per-triangle (T,) arrays of the affine map to barycentrics, ``(b0, b1) = M^-1 (x - p2)``
    with ``M = [p0 - p2, p1 - p2]`` (rows of ``M^-1``, then ``p2``). Computed here, not read from
    ``Delaunay.transform``, which took ~90 ms for 500 triangles; gathering six flat arrays per
    pixel is also cheaper than gathering a (T, 3, 2) array."""
    p = tri.points[tri.simplices]                                           # (T, 3, 2)
    m00, m10 = p[:, 0, 0] - p[:, 2, 0], p[:, 0, 1] - p[:, 2, 1]             # columns p0 - p2, p1 - p2
    m01, m11 = p[:, 1, 0] - p[:, 2, 0], p[:, 1, 1] - p[:, 2, 1]
    det = m00 * m11 - m01 * m10
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
    return m11 * inv, -m01 * inv, -m10 * inv, m00 * inv, p[:, 2, 0].copy(), p[:, 2, 1].copy()


def _barycentric(coeffs: tuple[np.ndarray, ...], simplex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(M, 3) barycentric coordinates of pixels ``(u, v)`` (M,) each in triangles ``simplex`` (M,)."""
    a, b, c, d, r0, r1 = coeffs
    du, dv = u - r0[simplex], v - r1[simplex]
    out = np.empty((simplex.shape[0], 3))
    out[:, 0] = a[simplex] * du + b[simplex] * dv
    out[:, 1] = c[simplex] * du + d[simplex] * dv
    out[:, 2] = 1.0 - out[:, 0] - out[:, 1]
    return out


@dataclass
class NoCompleterConfig:
    """No depth completion: the prior is all zeros (0 = no prior)."""


class NoCompleter(DepthCompleter):
    """Returns a zero prior of the sparse map's shape (0 = no prior)."""
    concurrent = True   # no state changes per call (pipeline.depth_workers)

    gives_prior = False  # declared to smapkit.testing: zeros by design, not a depth estimate

    def __init__(self, config: NoCompleterConfig | None = None) -> None:
        self.config = config or NoCompleterConfig()

    def complete(self, image: np.ndarray, sparse_depth: np.ndarray,
                 camera: PinholeCamera) -> DepthPrior:
        return DepthPrior(np.zeros(np.shape(sparse_depth), np.float32))


SPEC = PluginSpec(name="interp", config=InterpolationCompleterConfig,
                  description="plain interpolation of sparse depth (Delaunay, linear in 1/z)",
                  target=InterpolationCompleter)

NONE_SPEC = PluginSpec(name="none", config=NoCompleterConfig,
                       description="no depth completion: an all-zero prior (0 = no prior)",
                       target=NoCompleter)
