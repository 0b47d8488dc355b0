"""benchmarks/cpu_timeline.py: roles, binning, the mapping period, and one small real run."""
from __future__ import annotations

import json
import sys

import pytest


def test_roles_come_from_the_thread_names(load_script):
    tl = load_script("cpu_timeline")
    assert tl.role_of("smapkit-tracker", True) == "tracker"
    assert [tl.role_of(n, False) for n in ("smapkit-depth-0", "smapkit-depth", "smapkit-fusion", "smapkit-mesher")] \
        == ["depth", "depth", "fusion", "meshing"]
    assert tl.role_of("python", True) == "main" and tl.role_of("python", False) == "other"
    # frames read ahead and sent to the tracker's process: work the main thread did
    assert tl.role_of("smapkit-reader", False) == tl.role_of("smapkit-sender", False) == "main"


def test_cpu_is_binned_per_second_from_cumulative_thread_times(load_script):
    tl = load_script("cpu_timeline")
    samples = [[0.0, {"1/1": ("main", 0.1)}],
               [0.6, {"1/1": ("main", 0.5)}],
               [1.2, {"1/1": ("main", 0.9), "1/2": ("depth", 0.3)}],     # a thread appears with its own CPU
               [2.4, {"1/1": ("main", 1.0), "1/2": ("depth", 1.3)}]]
    bins = tl.bin_by_second(samples)
    assert [b["t"] for b in bins] == [0.0, 1.0, 2.0]
    assert bins[0]["main"] == pytest.approx(0.5) and bins[1]["main"] == pytest.approx(0.4)
    assert bins[1]["depth"] == pytest.approx(0.3) and bins[2]["depth"] == pytest.approx(1.0)
    assert sum(b["tracker"] for b in bins) == 0


def test_the_mapping_period_ends_at_the_tracked_line_and_counts_depth_idle_seconds(load_script):
    tl = load_script("cpu_timeline")
    bins = [{"t": float(i), **{r: 0.0 for r in tl.ROLES}} for i in range(10)]
    for b in bins[2:6]:
        b["tracker"] = 1.0                    # the tracker alone: depth idle
    for b in bins[6:9]:
        b["tracker"], b["depth"] = 0.8, 1.0
    events = [{"t": 9.0, "what": "tracked 300 frames, 35 keyframes, 33 mapped, 7.0 s wall"}]
    s = tl.summarise(bins, events, {"wall_s": 7.0, "timing_ms": {"realtime_factor": 0.5}})
    assert s["mapping_period_s"] == [2.0, 9.0]
    assert s["depth_idle_s"] == 4 and s["first_depth_s"] == 4.0
    assert s["mapping_cores_mean"] == pytest.approx((4 * 1.0 + 3 * 1.8) / 7, abs=0.01)
    assert s["cpu_s"]["tracker"] == pytest.approx(6.4)


@pytest.mark.slow   # a benchmark's end-to-end run (19 s); the sampling and binning are tested above
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc: Linux only")
def test_a_small_run_shows_its_depth_and_fusion_threads(load_script, tmp_path):
    tl = load_script("cpu_timeline")
    code = tl.main(["--name", "tiny", "--out", str(tmp_path / "out"), "--work", str(tmp_path / "work"), "--",
                    "+experiment=oracle", "dataset.width=128", "dataset.height=96", "dataset.duration_s=3",
                    "completer.height=96", "mvs.height=96", "evaluation.mesh_samples=5000"])
    assert code == 0
    result = json.loads((tmp_path / "out" / "cpu_timeline_tiny.json").read_text())
    s = result["summary"]
    assert s["cpu_s"]["depth"] > 0 and s["cpu_s"]["fusion"] > 0 and s["cpu_s"]["main"] > 0
    assert s["mapping_period_s"] and 0 < s["mapping_cores_mean"] <= 2.5
    assert (tmp_path / "out" / "cpu_timeline_tiny.png").stat().st_size > 1000
    md = (tmp_path / "out" / "cpu_timeline_tiny.md").read_text()
    assert "Mapping period" in md and "| depth |" in md
