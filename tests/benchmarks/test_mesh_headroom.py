"""benchmarks/mesh_headroom.py's masks: the multi-view disagreement on a rendered wall
(exact depth agrees in every neighbour that sees it; a pixel pushed 10 % back agrees in none) and
the oracle masks against ground truth."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from smapkit.core.types import PinholeCamera

ROOT = Path(__file__).resolve().parents[2]
CAMERA = PinholeCamera(64, 48, 40.0, 40.0, 31.5, 23.5)


def _load(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("mesh_headroom", ROOT / "benchmarks" / "mesh_headroom.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _wall_views(n: int = 5, h: int = 48, w: int = 64, distance: float = 2.0):
    """Depth of the plane z = distance seen by cameras slid along x (no rotation)."""
    poses = []
    for i in range(n):
        T = np.eye(4)
        T[0, 3] = 0.05 * i
        poses.append(T)
    return [np.full((h, w), distance, np.float32) for _ in range(n)], poses


def test_exact_depth_agrees_with_every_neighbour_and_a_shifted_pixel_with_none(monkeypatch):
    bench = _load(monkeypatch)
    depths, poses = _wall_views()
    depths[2][20, 30] *= 1.10
    count = (bench.neighbour_disagreement(depths, poses, CAMERA, 2, neighbours=5) < 0.02).sum(0)
    assert count[20, 30] == 0
    assert count[24, 32] == 4          # seen by all four other views
    assert count[:, 0].max() == 2      # the left edge leaves the two views shifted right of it
    depths[3][:] = 0                   # a view without depth agrees with nothing
    assert (bench.neighbour_disagreement(depths, poses, CAMERA, 2, neighbours=5) < 0.02).sum(0)[24, 32] == 3


def test_oracle_masks_keep_only_pixels_within_the_threshold(monkeypatch):
    bench = _load(monkeypatch)
    depths, poses = _wall_views(n=2)
    gts = [d.copy() for d in depths]
    depths[0][0, :10] *= 1.03
    depths[0][1, :10] = 0
    rel_errors = [np.where(g > 0, np.abs(d - g) / g, np.inf) for d, g in zip(depths, gts)]
    masks = bench.masks_of(depths, rel_errors, poses, CAMERA)
    assert set(masks) >= {"all", "oracle rel < 0.02", "oracle rel < 0.05"}
    assert not masks["all"][0][1, :10].any() and masks["all"][0][0, :10].all()
    assert not masks["oracle rel < 0.02"][0][0, :10].any()
    assert masks["oracle rel < 0.05"][0][0, :10].all()
