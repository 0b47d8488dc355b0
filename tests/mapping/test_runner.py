"""The runner's write path: sequential runs are reproducible bit for bit."""
import json

import pytest

from smapkit.mapping.config import compose_config
from smapkit.mapping.runner import run

# planesweep (a real MVS) with few planes and a short sequence, so two runs stay cheap
SMALL = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "mvs=planesweep", "mvs.num_planes=16",
         "evaluation.mesh_samples=5000", "pipeline.parallel=false"]


def _accuracy(metrics: dict) -> dict:
    """Every score of metrics.json (not timing, wall time or memory, which vary)."""
    return {k: v for k, v in metrics.items() if k not in ("timing_ms", "wall_s", "memory", "backlog")}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    cfg = compose_config([*SMALL, f"dataset.cache_dir={cache}"])
    dirs = [tmp_path_factory.mktemp(f"run{i}") for i in range(2)]
    return [run(cfg, d) for d in dirs], dirs


def test_sequential_runs_are_bit_identical(two_runs):
    (m1, m2), (a, b) = two_runs
    assert m1["mapped_keyframes"] >= 2
    assert (a / "trajectory.txt").read_bytes() == (b / "trajectory.txt").read_bytes()
    depth = sorted(p.relative_to(a) for p in (a / "keyframes").rglob("*.png"))
    assert depth and depth == sorted(p.relative_to(b) for p in (b / "keyframes").rglob("*.png"))
    for rel in depth:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    assert (a / "keyframes" / "poses.txt").read_bytes() == (b / "keyframes" / "poses.txt").read_bytes()
    assert (a / "mesh.ply").read_bytes() == (b / "mesh.ply").read_bytes()
    assert _accuracy(m1) == _accuracy(m2)
    assert _accuracy(json.loads((a / "metrics.json").read_text())) == _accuracy(json.loads((b / "metrics.json").read_text()))
    assert {"trajectory", "depth", "depth_fused", "mesh"} <= set(m1)
