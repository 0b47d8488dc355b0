"""benchmarks/reliability.py's run harness, with a stand-in for ``python -m smapkit`` (a
shell script): a run past ``--run-timeout`` is sent SIGTERM and reported as cut with its own
exit status, the SIGTERM-after-K-keyframes run is timed, and the report names both."""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

FAKE_SMAPKIT = r"""#!/bin/bash
# stands in for `python -m smapkit ... hydra.run.dir=DIR`: one depth map per 0.2 s; on SIGTERM
# writes metrics.json and exits 143, as the real CLI does
for a in "$@"; do case "$a" in hydra.run.dir=*) dir="${a#hydra.run.dir=}";; esac; done
mkdir -p "$dir/keyframes/depth"
stop() { echo '{"frames": 7, "keyframes": 3, "mapped_keyframes": 2, "interrupted": true, "signal": "SIGTERM",
  "backlog": {"policy": "wait", "waits": 4, "wait_s": 1.5, "dropped_keyframes": 0, "dropped_on_stop": 1},
  "memory": {"peak_rss_mb": 12.5}}' > "$dir/metrics.json"; : > "$dir/mesh.ply"; exit 143; }
trap stop TERM
for i in $(seq 1 600); do : > "$dir/keyframes/depth/$i.png"; sleep 0.2; done
"""


def _load(monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("reliability_bench", ROOT / "benchmarks" / "reliability.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    fake = tmp_path / "fake_python"
    fake.write_text(FAKE_SMAPKIT)
    fake.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(fake))  # restored after the test
    return module


def test_a_run_past_the_timeout_is_cut_with_sigterm_and_reported_so(monkeypatch, tmp_path):
    bench = _load(monkeypatch, tmp_path)
    cut = bench.run_smapkit(["pipeline.backlog=wait"], tmp_path / "wait", timeout_s=2.0)
    assert cut["exit_status"] == 143 and cut["cut_after_s"] >= 2.0 and cut["killed"] is False
    assert cut["metrics"]["backlog"]["waits"] == 4 and cut["outputs"]["metrics.json"]
    assert set(cut["load_1min"]) == {"min", "mean", "max"} and cut["rss_samples"] >= 1
    timed = bench.run_smapkit(["pipeline.backlog=wait"], tmp_path / "sigterm", sigterm_after=3)
    assert timed["exit_status"] == 143 and "cut_after_s" not in timed and timed["sigterm_to_exit_s"] >= 0
    result = {"command": "python benchmarks/reliability.py", "date": "d", "commit": "c",
              "machine": {"cpus": 2, "processor": "x", "platform": "p", "python": "3", "load_average_1min": 1.0},
              "niceness": 10, "load_during": "1 to 2, mean 1.5", "sequence": "s", "note": "why shorter",
              "runs": {"wait": cut, "sigterm": timed}}
    text = bench.markdown(result)
    assert "143 (cut by --run-timeout after" in text and "Note: why shorter" in text
    assert text.count("| wait | 143 (cut") == 1 and "| sigterm | 143 |" in text
    json.dumps(result)  # the report is plain JSON
