"""benchmarks/allocator.py: medians per setting over the alternating trial processes, and the report."""
from __future__ import annotations


def _trial(on: bool, wall: float, faults: float, rss: float) -> dict:
    part = {"wall_ms": wall, "user_ms": wall * 0.8, "sys_ms": wall * 0.2, "minor_faults": faults}
    return {"setting": "on" if on else "off", "applied": on, "peak_rss_mb": rss,
            "parts": {"check": part, "networks": dict(part), "training step": dict(part)}}


def test_each_setting_is_summarised_by_its_own_trials(load_script):
    bench = load_script("allocator")
    trials = [_trial(False, 300, 9000, 900), _trial(True, 200, 10, 800), _trial(False, 500, 9500, 910),
              _trial(True, 210, 20, 820), _trial(False, 310, 8000, 905), _trial(True, 900, 30, 810)]
    s = bench.summary(trials)
    assert s["off"]["check"]["wall_ms"] == 310 and s["on"]["check"]["wall_ms"] == 210   # medians, not means
    assert s["off"]["networks"]["minor_faults"] == 9000 and s["on"]["peak_rss_mb"] == 810
    md = bench.markdown({"summary": s, "trials": 3, "command": "python benchmarks/allocator.py", "date": "d",
                         "commit": "c", "note": "", "machine": {"cpus": 2, "processor": "p", "platform": "x",
                                                                "python": "3.11", "load_average_1min": 0.1}})
    assert "large" not in s                                            # a setting without trials is left out
    assert "| check | 310 | 210 |" in md and "905 MB off, 810 MB on." in md
