"""Reliability of long runs: memory, backlog and the time from SIGTERM to exit.

Three runs of ``python -m smapkit`` (subprocesses, as a user or a cluster runs it) on a
long synthetic sequence (default 10 minutes at 10 fps, 160x120: 6000 frames, rendered once
into the cache):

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
``benchmarks/results``).

    python benchmarks/reliability.py [--quick] [--out DIR]

``--quick`` uses a 60-second sequence and shorter runs.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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
    """Run the CLI, sampling its RSS each second; optionally SIGTERM it after N keyframes."""
    cmd = [sys.executable, "-m", "smapkit", *args, f"hydra.run.dir={run_dir}"]
    t0 = time.monotonic()
    run_dir.mkdir(parents=True, exist_ok=True)
    console = open(run_dir.parent / f"{run_dir.name}.console.txt", "w+")  # a pipe would fill and block the run
    proc = subprocess.Popen(cmd, stdout=console, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    samples: list[tuple[float, float]] = []
    sent_at = None
    depth_dir = run_dir / "keyframes" / "depth"
    while proc.poll() is None:
        r = rss_mb(proc.pid)
        if r is not None:
            samples.append((round(time.monotonic() - t0, 1), round(r, 1)))
        if sigterm_after is not None and sent_at is None and depth_dir.is_dir() \
                and len(list(depth_dir.glob("*.png"))) >= sigterm_after:
            proc.send_signal(signal.SIGTERM)
            sent_at = time.monotonic()
        if time.monotonic() - t0 > timeout_s:
            proc.kill()
            break
        time.sleep(1.0 if sent_at is None else 0.05)
    proc.wait()
    end = time.monotonic()
    console.seek(0)
    err = console.read()
    console.close()
    out = {"command": " ".join(["python -m smapkit", *args]), "exit_status": proc.returncode,
           "wall_s": round(end - t0, 1), "rss_samples": len(samples)}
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
    m = result["machine"]
    lines = ["# Reliability of long runs", "",
             f"Command: `{result['command']}`; {result['date']}, commit {result['commit']}.",
             f"Machine: {m['cpus']} CPUs, {m['platform']}, Python {m['python']}; 1-minute load average "
             f"at the start {m['load_start']} and at the end {m['load_end']} (shared machine: other jobs "
             f"slow the runs).", "",
             f"Sequence: {result['sequence']}.", "",
             "| run | exit | wall (s) | frames | keyframes | mapped | backlog | peak RSS (MiB, metrics / sampled) "
             "| RSS at 25/50/75/100 % (MiB) | SIGTERM to exit (s) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in result["runs"].items():
        met = r.get("metrics", {})
        b = met.get("backlog") or {}
        backlog = (f"{b.get('policy')}: {b.get('dropped_keyframes', 0)} dropped, {b.get('waits', 0)} waits "
                   f"({b.get('wait_s', 0)} s), {b.get('dropped_on_stop', 0)} dropped on stop") if b else "-"
        peak = (met.get("memory") or {}).get("peak_rss_mb")
        lines.append(f"| {name} | {r['exit_status']} | {r['wall_s']} | {met.get('frames')} | {met.get('keyframes')} | "
                     f"{met.get('mapped_keyframes')} | {backlog} | {peak} / {r.get('peak_rss_sampled_mb')} | "
                     f"{r.get('rss_quarters_mb', '-')} | {r.get('sigterm_to_exit_s', '-')} |")
    lines += ["", "Commands:", ""]
    lines += [f"- {name}: `{r['command']}`" for name, r in result["runs"].items()]
    lines += ["", "The SIGTERM run maps the queued keyframes (at most `pipeline.grace_s`, 20 s by default) "
              "and writes every output before it exits with status 143; the time includes scoring the "
              "interrupted run for `metrics.json`."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seconds", type=float, default=None, help="sequence length (default 600, quick 60)")
    ap.add_argument("--wait-frames", type=int, default=None)
    ap.add_argument("--sigterm-after", type=int, default=5)
    args = ap.parse_args()
    seconds = args.seconds or (60.0 if args.quick else 600.0)
    wait_frames = args.wait_frames or (100 if args.quick else 40)
    seq = ["dataset.width=160", "dataset.height=120", "dataset.fps=10", f"dataset.duration_s={seconds:g}",
           "evaluation.mesh_samples=50000"]

    from smapkit.datasets.synthetic import SyntheticConfig, sequence_config
    from smapkit.world.sequence import ensure_sequence

    t0 = time.monotonic()
    path = ensure_sequence(sequence_config(SyntheticConfig(width=160, height=120, fps=10.0, duration_s=seconds)))
    render_s = time.monotonic() - t0
    load_start = round(os.getloadavg()[0], 2)
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        runs["long"] = run_smapkit([*seq, "pipeline.backlog=drop_oldest"], tmp / "long")
        runs["wait"] = run_smapkit([*seq, "pipeline.backlog=wait", f"pipeline.max_frames={wait_frames}"],
                                   tmp / "wait")
        runs["sigterm"] = run_smapkit([*seq, "pipeline.backlog=wait"], tmp / "sigterm",
                                      sigterm_after=args.sigterm_after)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=ROOT).stdout.strip()
    result = {"command": "python benchmarks/reliability.py" + (" --quick" if args.quick else ""),
              "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "commit": commit,
              "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                          "python": platform.python_version(), "load_start": load_start,
                          "load_end": round(os.getloadavg()[0], 2)},
              "sequence": f"{seconds:g} s at 10 fps, 160x120 ({int(seconds * 10)} frames), cached at {path} "
                          f"(ready after {render_s:.0f} s)",
              "runs": runs}
    args.out.mkdir(parents=True, exist_ok=True)
    name = "reliability_quick" if args.quick else "reliability"
    (args.out / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / f"{name}.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
