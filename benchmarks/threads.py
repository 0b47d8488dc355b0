"""Thread budget and live mode of the default run (ground-truth poses): ``pipeline.threads`` and depth workers.

    python benchmarks/threads.py                    # every setting twice, interleaved, then live mode
    python benchmarks/threads.py --rows lib,all1 --repeats 1
    python benchmarks/threads.py --summarise results/threads.json --note TEXT   # the report again, with a reading
    python benchmarks/threads.py --rows viewer_inline,viewer_background --live-repeats 0 --name meshing

Each row is ``python -m smapkit tracker=groundtruth`` (the default system with ground-truth
poses, as the committed reports were measured, on the default sequence) with a
``pipeline.threads`` or ``pipeline.depth_workers`` setting, run as a user runs it (a subprocess; ``OMP_NUM_THREADS`` and
``MKL_NUM_THREADS`` are removed from its environment so that ``lib`` is the libraries' own
default). The rows are run in turn, ``--repeats`` rounds, so a change in the machine's load
reaches every row alike; the report gives each row's median over its runs of the real-time
factor, per-stage milliseconds (``timing_ms``), frame-to-map latency and mesh F-score (which a
thread count must not change beyond float noise), and the effective thread counts
(``metrics.json`` ``threads``). The ``live`` rows run the same with
``pipeline.backlog=drop_oldest`` and report the keyframes dropped. The ``viewer_*`` rows
(``--name meshing``) run with ``viewer=rerun``: the observers' meshes extracted by the fusion
thread (``pipeline.mesh_in_background=false``, as before) or by the low-priority mesher thread.

Writes ``threads.json`` and ``threads.md`` into ``--out`` (default ``benchmarks/results``).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_common import (RESULTS, add_report_options, markdown_table, report_markdown, report_meta,
                          rewrite_report, track, write_results)

#: the overrides of every run: the default run with ground-truth poses (``BASE`` + a row's overrides)
BASE = ["progress.enabled=false", "tracker=groundtruth"]
ROWS = {   # name -> pipeline.threads / depth_workers overrides (null: the library's default)
    "lib": ["pipeline.threads.torch=null", "pipeline.threads.opencv=null", "pipeline.threads.open3d=null"],
    "all1": ["pipeline.threads.torch=1", "pipeline.threads.opencv=1", "pipeline.threads.open3d=1"],
    "torch2": ["pipeline.threads.torch=2", "pipeline.threads.opencv=1", "pipeline.threads.open3d=1"],
    "open3d2": ["pipeline.threads.torch=1", "pipeline.threads.opencv=1", "pipeline.threads.open3d=2"],
    "config": [],   # the shipped defaults of pipeline.threads
    "workers2": ["pipeline.depth_workers=2"],   # two depth-stage threads side by side
    "workers3": ["pipeline.depth_workers=3"],
}
#: the observers' meshes (viewer=rerun, headless: recording.rrd): extracted by the fusion thread
#: as before, or by the low-priority mesher thread (smapkit.mapping.mesher); --name meshing
MESH_ROWS = {
    "viewer_inline": ["viewer=rerun", "pipeline.mesh_in_background=false"],
    "viewer_background": ["viewer=rerun"],
}
LIVE = ["pipeline.backlog=drop_oldest"]
STAGES = ("tracking", "selection", "completion", "mvs", "fusion", "meshing")


def run_once(overrides: list[str], run_dir: Path, timeout_s: float) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    cmd = [sys.executable, "-m", "smapkit", *BASE, *overrides, f"hydra.run.dir={run_dir}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    m = json.loads((run_dir / "metrics.json").read_text())
    t = m["timing_ms"]
    return {"realtime_factor": t.get("realtime_factor"), "wall_s": m["wall_s"],
            **{f"{s}_ms": t.get(s) for s in STAGES},
            "latency_p50_s": (m.get("latency") or {}).get("p50_s"),
            "latency_p95_s": (m.get("latency") or {}).get("p95_s"),
            "mesh_fscore": (m.get("mesh") or {}).get("fscore"),
            "mesh_precision": (m.get("mesh") or {}).get("precision"),
            "mesh_recall": (m.get("mesh") or {}).get("recall"),
            "mesh_accuracy_m": (m.get("mesh") or {}).get("accuracy_m"),
            "mesh_completeness_m": (m.get("mesh") or {}).get("completeness_m"),
            "depth_abs_rel": (m.get("depth") or {}).get("abs_rel"), "keyframes": m["keyframes"],
            "mapped_keyframes": m["mapped_keyframes"], "dropped_keyframes": m["backlog"].get("dropped_keyframes"),
            "waits": m["backlog"].get("waits"), "threads": m.get("threads"),
            "observer_meshes": (m.get("observer_meshes") or {}).get("meshes"),
            "observer_mesh_ms": (m.get("observer_meshes") or {}).get("mean_ms"),
            "load_average_1min": round(os.getloadavg()[0], 2)}


def summary(runs: list[dict]) -> dict:
    """Medians of the numbers over a row's runs; the thread counts of its first run."""
    out = {"runs": len(runs), "threads": runs[0]["threads"]}
    for key, value in runs[0].items():
        if isinstance(value, (int, float)) and all(r[key] is not None for r in runs):
            out[key] = round(statistics.median(r[key] for r in runs), 4)
    out["mesh_fscore_all"] = [r["mesh_fscore"] for r in runs]
    out["realtime_factor_all"] = [r["realtime_factor"] for r in runs]
    return out


def markdown(meta: dict, rows: dict, settings: dict, note: str = "") -> str:
    def threads(r):
        t = r["threads"] or {}
        return f"{t.get('torch')} / {t.get('opencv')} / {t.get('open3d')}"

    columns = ["row", "overrides", "threads torch / cv / o3d", "runs", "RTF (each)", "wall s",
               *[f"{s} ms" for s in STAGES], "observer meshes (ms each)", "latency p50 / p95 s", "mesh F (each)",
               "kf mapped / made", "dropped"]
    table = [[name, " ".join(settings[name]) or "(shipped defaults)", threads(r), r["runs"],
              f"{r.get('realtime_factor')} ({', '.join(str(x) for x in r['realtime_factor_all'])})", r.get("wall_s"),
              *[r.get(f"{s}_ms") for s in STAGES],
              f"{r.get('observer_meshes')} ({r.get('observer_mesh_ms')})" if r.get("observer_meshes") else "",
              f"{r.get('latency_p50_s')} / {r.get('latency_p95_s')}",
              ", ".join(f"{f:.4f}" for f in r["mesh_fscore_all"] if f is not None),
              f"{r.get('mapped_keyframes')} / {r.get('keyframes')}", r.get("dropped_keyframes")]
             for name, r in rows.items()]
    return report_markdown("Thread budget and live mode of the default run, ground-truth poses", meta,
                           f"Each run: `python -m smapkit {' '.join(BASE)} OVERRIDES` without "
                           "`OMP_NUM_THREADS` / `MKL_NUM_THREADS` in its environment; rows taken in turn, "
                           "medians over the runs.", markdown_table(columns, table), note)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(ROWS),
                    help=f"comma-separated, of {', '.join(ROWS)} (default) and {', '.join(MESH_ROWS)}")
    ap.add_argument("--name", default="threads", help="report name (e.g. meshing for the MESH_ROWS)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--live-repeats", type=int, default=1, help="runs of the live row (0: none)")
    ap.add_argument("--work", type=Path, default=None, help="run folders (default: a temporary folder)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per run")
    add_report_options(ap, "threads")
    args = ap.parse_args()
    if args.summarise:
        rewrite_report(args.summarise, args.out, args.name, args.note,
                       lambda saved: markdown(saved, saved["rows"], saved["settings"], args.note))
        return
    meta = report_meta(args.note)
    names = args.rows.split(",")
    known = ROWS | MESH_ROWS
    unknown = [n for n in names if n not in known]
    if unknown:
        raise SystemExit(f"unknown rows {unknown}; rows: {', '.join(known)}")
    work = args.work or Path(tempfile.mkdtemp(prefix="smapkit_threads_"))
    settings = {n: known[n] for n in names} | ({"live": LIVE} if args.live_repeats else {})
    plan = [(n, i) for i in range(args.repeats) for n in names] + [("live", i) for i in range(args.live_repeats)]
    runs: dict[str, list[dict]] = {}
    for name, i in track(plan, "threads"):
        runs.setdefault(name, []).append(run_once(settings[name], work / f"{name}_{i}", args.timeout_s))
    rows = {name: summary(r) for name, r in runs.items()}
    write_results(args.out, args.name, {**meta, "settings": settings, "rows": rows, "runs": runs, "note": args.note},
                  markdown(meta, rows, settings, args.note))
    print(f"wrote {args.out / (args.name + '.md')}")


if __name__ == "__main__":
    main()
