"""The runner's write path: sequential runs are reproducible bit for bit."""
import dataclasses
import json

import numpy as np
import pytest

from smapkit.mapping.config import compose_config
from smapkit.mapping.runner import run

# planesweep (a real MVS) with few planes and a short sequence with ground-truth poses, so two runs stay cheap
SMALL = ["tracker=groundtruth", "dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "mvs=planesweep",
         "mvs.num_planes=16", "evaluation.mesh_samples=5000", "pipeline.parallel=false"]


def _accuracy(metrics: dict) -> dict:
    """Every score of metrics.json (not timing, wall time or memory, which vary)."""
    return {k: v for k, v in metrics.items() if k not in ("timing_ms", "wall_s", "memory", "backlog", "latency")}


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


def test_metrics_give_the_frame_to_map_latency_and_the_thread_counts(two_runs):
    (m1, m2), (a, _) = two_runs
    for m in (m1, json.loads((a / "metrics.json").read_text())):
        lat = m["latency"]
        assert lat["keyframes"] == m["mapped_keyframes"]
        assert 0 <= lat["p50_s"] <= lat["p95_s"] <= lat["max_s"] < m["wall_s"]
        assert set(m["threads"]) == {"torch", "opencv", "open3d", "cpus"}
        assert all(isinstance(n, int) and n >= 1 for n in m["threads"].values())
        assert m["keyframe_selection"] == {"windows": m["mapped_keyframes"], "skipped_covered": 0}
        assert "playback" not in m                       # frames read as fast as tracking goes


def test_metrics_summarise_latency_and_carry_the_backlog_drops():
    from smapkit.mapping.results import RunResult
    from smapkit.mapping.runner import _metrics

    cfg = compose_config(["evaluation.enabled=false"])
    backlog = {"policy": "drop_oldest", "waits": 0, "wait_s": 0.0, "dropped_keyframes": 3, "dropped_on_stop": 0,
               "max_depth_queue": 4, "abandoned_in_progress": 0}
    result = RunResult(timestamps_ns=[0, 10**9], world_T_cam=[np.eye(4)] * 2, tracking_ok=[True] * 2,
                       wall_s=2.0, backlog=backlog, latency_s=[0.4, 0.1, 0.2, 0.3, 1.0])
    metrics = _metrics(cfg, None, result, {}, {"dataset": "synthetic"})
    assert metrics["backlog"]["dropped_keyframes"] == 3
    assert metrics["latency"] == {"p50_s": 0.3, "p95_s": 0.88, "max_s": 1.0, "keyframes": 5}
    assert "latency" not in _metrics(cfg, None, RunResult(), {}, {"dataset": "synthetic"})  # nothing fused
    paced = {"rate": 1.0, "frames": 2, "frames_late": 1, "mean_lag_s": 0.03, "max_lag_s": 0.06}
    assert _metrics(cfg, None, RunResult(timestamps_ns=[0, 10**9], world_T_cam=[np.eye(4)] * 2, wall_s=1.0,
                                         playback=paced), {}, {"dataset": "synthetic"})["playback"] == paced
    late = RunResult(timestamps_ns=[0, 10**9], world_T_cam=[np.eye(4)] * 2, tracking_ok=[True] * 2, wall_s=2.0,
                     latency_s=[0.2], latency_late_s=[5.0, 7.0])   # keyframes the tracker posed after their frame
    assert _metrics(cfg, None, late, {}, {"dataset": "synthetic"})["latency"] == {
        "p50_s": 0.2, "p95_s": 0.2, "max_s": 0.2, "keyframes": 1,
        "posed_late": {"p50_s": 6.0, "p95_s": 6.9, "max_s": 7.0, "keyframes": 2}}


def test_an_mvs_needing_decoder_features_refuses_a_completer_without_them():
    """Declared needs, not plugin names: mvs=spa declares requires_decoder_features, and only a
    completer declaring provides_decoder_features (completer=spa) satisfies it."""
    from smapkit.core.errors import SmapkitError
    from smapkit.core.interfaces import DepthCompleter, MVSNet
    from smapkit.core.registry import default_registry
    from smapkit.mapping.runner import _check_prior_features
    from smapkit.testing import build

    class NeedsFeatures(MVSNet):
        requires_decoder_features = True

        def predict(self, window, prior):
            raise NotImplementedError

    class GivesFeatures(DepthCompleter):
        provides_decoder_features = True

        def complete(self, image, sparse_depth, camera):
            raise NotImplementedError

    names = {"mvs": "spa", "completer": "interp"}
    with pytest.raises(SmapkitError, match=r"^mvs=spa needs a completer that provides decoder features "
                                           r"\(completer=spa\), not completer=interp; add completer=spa$"):
        _check_prior_features({"mvs": NeedsFeatures(), "completer": build("completer", "interp")}, names,
                              default_registry())
    _check_prior_features({"mvs": NeedsFeatures(), "completer": GivesFeatures()}, names, default_registry())
    _check_prior_features({"mvs": build("mvs", "planesweep"), "completer": build("completer", "none")}, names,
                          default_registry())


def test_the_metrics_read_a_trackers_declared_stats_and_stage_timing():
    from smapkit.core.capabilities import StageTiming, PluginStats
    from smapkit.mapping.results import RunResult
    from smapkit.mapping.runner import _metrics

    class Timed:
        def stage_timing_ms(self):
            return {"backend": 2.5, "tracking": 99.0}     # the pipeline's own key is not overwritten

        def stats(self):
            return {"initialisations": 1}

    class Plain:
        stats = None                                     # not a PluginStats

    assert isinstance(Timed(), StageTiming) and isinstance(Timed(), PluginStats)
    assert not isinstance(Plain(), PluginStats)
    cfg = compose_config(["evaluation.enabled=false"])
    result = RunResult(timestamps_ns=[0, 10**9], world_T_cam=[np.eye(4)] * 2, tracking_ok=[True] * 2,
                       timings_ms={"tracking": 1.0}, wall_s=1.0)
    names = {"dataset": "synthetic"}
    metrics = _metrics(cfg, None, result, {}, names, tracker=Timed())
    assert metrics["tracker"] == {"initialisations": 1}
    assert metrics["timing_ms"]["backend"] == 2.5 and metrics["timing_ms"]["tracking"] == 1.0
    assert "tracker" not in _metrics(cfg, None, result, {}, names, tracker=Plain())


# --- pipeline.refuse_moved ---------------------------------------------------------------------
from smapkit_plugins.trackers.groundtruth import SPEC as GROUND_TRUTH  # noqa: E402

from .conftest import GrowsAtTheEnd  # noqa: E402


GROWS = dataclasses.replace(GROUND_TRUTH, target=GrowsAtTheEnd)


def _with_growing_tracker():
    from importlib.metadata import EntryPoint, entry_points

    from smapkit.core.registry import Registry

    def discover(group):
        found = list(entry_points(group=group))
        if group == "smapkit.trackers":
            found = [e for e in found if e.name != "groundtruth"] + \
                    [EntryPoint(name="groundtruth", value=f"{__name__}:GROWS", group=group)]
        return found
    return Registry(discover)


def test_keyframes_moved_after_fusion_are_fused_again_and_written_as_fused(tmp_path):
    from smapkit.io.depth import read_keyframes

    cfg = compose_config([*SMALL, f"dataset.cache_dir={tmp_path / 'cache'}", "pipeline.refuse_moved=true"])
    metrics = run(cfg, tmp_path / "run", registry=_with_growing_tracker())
    again = metrics["refusion"]
    assert again["moved"] == again["keyframes"] == metrics["mapped_keyframes"] >= 2
    assert again["scale_min"] == pytest.approx(1.1, abs=0.01) and metrics["timing_ms"]["refusion"] > 0
    rows = (tmp_path / "run" / "keyframes" / "poses.txt").read_text().splitlines()
    assert len(rows) == metrics["mapped_keyframes"]           # written again: one row per keyframe
    plain = run(compose_config([*SMALL, f"dataset.cache_dir={tmp_path / 'cache'}"]), tmp_path / "plain")
    assert "refusion" not in plain
    moved = {r.timestamp_ns: r for r in read_keyframes(tmp_path / "run" / "keyframes")}
    for r in read_keyframes(tmp_path / "plain" / "keyframes"):
        valid = r.depth > 0
        np.testing.assert_allclose(moved[r.timestamp_ns].depth[valid], 1.1 * r.depth[valid], rtol=0.012, atol=2e-3)
