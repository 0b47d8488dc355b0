"""Reliability of long runs: memory, backlog and the time from SIGTERM to exit.

Three runs of ``python -m smapkit tracker=groundtruth`` (the default system with ground-truth
poses; subprocesses, as a user or a cluster runs it) on a long synthetic sequence (default 10
minutes at 10 fps, 160x120: 6000 frames, rendered once into the cache):

1. ``long``: the whole sequence with ``pipeline.backlog=drop_oldest`` (live use: mapping
   that falls behind drops the oldest queued keyframe instead of slowing tracking). The
   resident set of the process is sampled every second from ``/proc``; peak RSS, the RSS at
   each quarter of the run and the drop counts are reported, with ``metrics.json``'s own
   ``memory.peak_rss_mb``.
2. ``wait``: the first ``--wait-frames`` frames with ``pipeline.backlog=wait`` (no keyframe
   lost; the number of waits and the time tracking spent waiting are reported).
3. ``sigterm``: a ``wait`` run sent SIGTERM once ``--sigterm-after`` keyframe depth maps
   exist; the seconds from the signal to the exit, the exit status and which outputs exist.

Writes ``reliability.json`` and ``reliability.md`` into ``--out`` (default
``benchmarks/results``), with the command, date, commit and the machine's load (sampled with
the memory, per run: a shared machine slows every timing).

    nice -n 10 python benchmarks/reliability.py [--quick] [--seconds S] [--wait-frames N]
        [--sigterm-after K] [--run-timeout S] [--note TEXT] [--out DIR]

``--quick`` uses a 60-second sequence and shorter runs. A run still going after
``--run-timeout`` seconds is sent SIGTERM (it writes its outputs) and reported as cut, with
its exit status, never edited by hand; ``--note`` adds the reason for a shorter setting to
the report.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_common import ROOT, header, header_markdown, write_results


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def run_smapkit(args: list[str], run_dir: Path, *, sigterm_after: int | None = None,
                timeout_s: float = 7200) -> dict:
    """Run the CLI, sampling its RSS and the load each second; optionally SIGTERM it after N
    keyframes. After ``timeout_s`` it is sent SIGTERM (``cut``), 120 s later killed."""
    cmd = [sys.executable, "-m", "smapkit", *args, f"hydra.run.dir={run_dir}"]
    t0 = time.monotonic()
    run_dir.mkdir(parents=True, exist_ok=True)
    console = open(run_dir.parent / f"{run_dir.name}.console.txt", "w+")  # a pipe would fill and block the run
    proc = subprocess.Popen(cmd, stdout=console, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    samples: list[tuple[float, float]] = []
    loads: list[float] = []
    sent_at = cut_at = None
    killed = False
    depth_dir = run_dir / "keyframes" / "depth"
    while proc.poll() is None:
        r = rss_mb(proc.pid)
        if r is not None:
            samples.append((round(time.monotonic() - t0, 1), round(r, 1)))
            loads.append(os.getloadavg()[0])
        if sigterm_after is not None and sent_at is None and depth_dir.is_dir() \
                and len(list(depth_dir.glob("*.png"))) >= sigterm_after:
            proc.send_signal(signal.SIGTERM)
            sent_at = time.monotonic()
        if cut_at is None and sent_at is None and time.monotonic() - t0 > timeout_s:
            proc.send_signal(signal.SIGTERM)  # cut: it still writes its outputs
            cut_at = time.monotonic()
        if cut_at is not None and time.monotonic() - cut_at > 120:
            proc.kill()
            killed = True
            break
        time.sleep(1.0 if sent_at is None else 0.05)
    proc.wait()
    end = time.monotonic()
    console.seek(0)
    err = console.read()
    console.close()
    out = {"command": " ".join(["python -m smapkit", *args]), "exit_status": proc.returncode,
           "wall_s": round(end - t0, 1), "rss_samples": len(samples)}
    if cut_at is not None:
        out["cut_after_s"] = round(cut_at - t0, 1)
        out["killed"] = killed
    if loads:
        out["load_1min"] = {"min": round(min(loads), 2), "mean": round(sum(loads) / len(loads), 2),
                            "max": round(max(loads), 2)}
    if samples:
        rss = [s[1] for s in samples]
        out["peak_rss_sampled_mb"] = max(rss)
        out["rss_quarters_mb"] = [rss[min(len(rss) - 1, int(q * (len(rss) - 1)))] for q in (0.25, 0.5, 0.75, 1.0)]
    if sent_at is not None:
        out["sigterm_to_exit_s"] = round(end - sent_at, 2)
    metrics_path = run_dir / "metrics.json"
    if metrics_path.is_file():
        m = json.loads(metrics_path.read_text())
        out["metrics"] = {k: m.get(k) for k in ("frames", "keyframes", "mapped_keyframes", "interrupted",
                                                 "signal", "backlog", "faults", "memory")}
        out["metrics"]["faults"] = {k: (m.get("faults") or {}).get(k) for k in ("policy", "total", "counts")}
        out["metrics"]["fps"] = m.get("timing_ms", {}).get("fps")
        out["metrics"]["mesh_fscore"] = m.get("mesh", {}).get("fscore")
    out["outputs"] = {name: (run_dir / name).is_file() for name in ("mesh.ply", "trajectory.txt", "metrics.json")}
    out["temporary_files_left"] = len(list(run_dir.rglob(".*.tmp*")))
    if proc.returncode not in (0, 143):
        out["stderr_tail"] = err[-2000:]
    return out


def markdown(result: dict) -> str:
    lines = ["# Reliability of long runs", "", *header_markdown(result),
             f"Load average (1 min) sampled during the runs: {result['load_during']}; niceness "
             f"{result['niceness']}.", "",
             f"Sequence: {result['sequence']}.", "",
             "| run | exit | wall (s) | frames | keyframes | mapped | backlog | peak RSS (MiB, metrics / sampled) "
             "| RSS at 25/50/75/100 % (MiB) | SIGTERM to exit (s) | load 1 min (min / mean / max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in result["runs"].items():
        met = r.get("metrics", {})
        b = met.get("backlog") or {}
        backlog = (f"{b.get('policy')}: {b.get('dropped_keyframes', 0)} dropped, {b.get('waits', 0)} waits "
                   f"({b.get('wait_s', 0)} s), {b.get('dropped_on_stop', 0)} dropped on stop") if b else "-"
        peak = (met.get("memory") or {}).get("peak_rss_mb")
        load = r.get("load_1min") or {}
        exit_text = str(r["exit_status"]) + (f" (cut by --run-timeout after {r['cut_after_s']} s)"
                                             if "cut_after_s" in r else "")
        lines.append(f"| {name} | {exit_text} | {r['wall_s']} | {met.get('frames')} | {met.get('keyframes')} | "
                     f"{met.get('mapped_keyframes')} | {backlog} | {peak} / {r.get('peak_rss_sampled_mb')} | "
                     f"{r.get('rss_quarters_mb', '-')} | {r.get('sigterm_to_exit_s', '-')} | "
                     f"{load.get('min', '-')} / {load.get('mean', '-')} / {load.get('max', '-')} |")
    lines += ["", "Commands:", ""]
    lines += [f"- {name}: `{r['command']}`" for name, r in result["runs"].items()]
    lines += ["", "The SIGTERM run maps the queued keyframes (at most `pipeline.grace_s`, 20 s by default) "
              "and writes every output before it exits with status 143; the time includes scoring the "
              "interrupted run for `metrics.json`."]
    if result.get("note"):
        lines += ["", f"Note: {result['note']}"]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seconds", type=float, default=None, help="sequence length (default 600, quick 60)")
    ap.add_argument("--wait-frames", type=int, default=None)
    ap.add_argument("--sigterm-after", type=int, default=5)
    ap.add_argument("--run-timeout", type=float, default=7200.0, help="seconds before a run is cut (SIGTERM)")
    ap.add_argument("--note", default="", help="why a shorter setting was used (goes into the report)")
    args = ap.parse_args()
    seconds = args.seconds or (60.0 if args.quick else 600.0)
    wait_frames = args.wait_frames or (100 if args.quick else 40)
    seq = ["tracker=groundtruth", "dataset.width=160", "dataset.height=120", "dataset.fps=10", f"dataset.duration_s={seconds:g}",
           "evaluation.mesh_samples=50000"]

    from smapkit.datasets.synthetic import SyntheticConfig, sequence_config
    from smapkit.world.sequence import ensure_sequence

    meta = header()
    t0 = time.monotonic()
    path = ensure_sequence(sequence_config(SyntheticConfig(width=160, height=120, fps=10.0, duration_s=seconds)))
    render_s = time.monotonic() - t0
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        timeout = {"timeout_s": args.run_timeout}
        runs["long"] = run_smapkit([*seq, "pipeline.backlog=drop_oldest"], tmp / "long", **timeout)
        runs["wait"] = run_smapkit([*seq, "pipeline.backlog=wait", f"pipeline.max_frames={wait_frames}"],
                                   tmp / "wait", **timeout)
        runs["sigterm"] = run_smapkit([*seq, "pipeline.backlog=wait"], tmp / "sigterm",
                                      sigterm_after=args.sigterm_after, **timeout)
    loads = [r["load_1min"] for r in runs.values() if "load_1min" in r]
    result = {**meta, "niceness": os.nice(0),
              "load_during": (f"{min(x['min'] for x in loads)} to {max(x['max'] for x in loads)}, mean "
                              f"{sum(x['mean'] for x in loads) / len(loads):.1f}") if loads else "-",
              "load_at_end": round(os.getloadavg()[0], 2),
              "sequence": f"{seconds:g} s at 10 fps, 160x120 ({int(seconds * 10)} frames), cached at {path} "
                          f"(ready after {render_s:.0f} s)",
              "note": args.note, "runs": runs}
    name = "reliability_quick" if args.quick else "reliability"
    text = markdown(result)
    write_results(args.out, name, result, text)
    print(text)


if __name__ == "__main__":
    main()
