"""Where a mapping run's two cores go over time: CPU use per thread role, second by second.

    python benchmarks/cpu_timeline.py                              # the shipped default run
    python benchmarks/cpu_timeline.py --name oracle -- +experiment=oracle
    python benchmarks/cpu_timeline.py --summarise results/cpu_timeline_default.json --note TEXT

The run is ``python -m smapkit progress.enabled=false hydra.run.dir=WORK/NAME OVERRIDES`` as a
user starts it. Every ``--interval`` seconds the script reads each thread's CPU time
(``/proc/<pid>/task/<tid>/stat``: user + system) of the run and of the processes it starts
(the tracker's own process), so this is Linux only. smapkit names its threads for the OS
(:mod:`smapkit.core.os_threads`), which gives the roles:

- ``tracker``: ``smapkit-tracker`` (the tracker in its own process, ``pipeline.tracker_process``);
- ``depth``: ``smapkit-depth*`` (selection, completion, MVS);
- ``fusion``: ``smapkit-fusion``; ``meshing``: ``smapkit-mesher``;
- ``main``: each process's main thread (the run's: imports, building the stages, reading
  frames, tracking when the tracker runs in-process, scoring and the outputs), and the threads
  that took over two of its jobs: ``smapkit-reader`` (frames read ahead, ``pipeline.read_ahead``)
  and ``smapkit-sender`` (frames sent to the tracker's process);
- ``other``: every other thread (library pools: OpenMP, TBB, the multiprocessing helpers).

The mapping period is the pipeline's own ``wall_s`` (``metrics.json``), ending at the run's
"tracked N frames" log line; events are the tracker's log lines (its start, its refinements).
``py-spy``'s stacks (``benchmarks/profile_run.py``) say what a thread does; this says when.

Writes ``cpu_timeline_<name>.{json,md,png}`` into ``--out`` (``benchmarks/results``).
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_common import add_report_options, markdown_table, report_markdown, report_meta, rewrite_report, write_results

ROOT = Path(__file__).resolve().parents[1]
ROLES = ("tracker", "depth", "fusion", "meshing", "main", "other")
_LOG_LINE = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]\[([^\]]+)\]\[(\w+)\] - (.*)$")


def role_of(comm: str, is_main: bool) -> str:
    """A thread's role from its OS name (``comm``) and whether it is its process's main thread."""
    if comm.startswith("smapkit-tracker"):
        return "tracker"
    if comm.startswith("smapkit-depth"):
        return "depth"
    if comm.startswith("smapkit-fusion"):
        return "fusion"
    if comm.startswith("smapkit-mesher"):
        return "meshing"
    return "main" if is_main or comm.startswith(("smapkit-reader", "smapkit-sender")) else "other"


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants (``/proc/<pid>/task/*/children``)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                todo += [int(c) for c in Path(f"/proc/{p}/task/{task}/children").read_text().split()]
        except OSError:
            pass
    return out


def read_threads(pid: int, ticks: float) -> dict[str, tuple[str, float]]:
    """``{"pid/tid": (role, CPU seconds so far)}`` of every thread of ``pid``'s process tree."""
    out = {}
    for p in _tree(pid):
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for tid in tasks:
            try:
                stat = Path(f"/proc/{p}/task/{tid}/stat").read_text()
            except OSError:
                continue
            comm = stat[stat.index("(") + 1:stat.rindex(")")]
            fields = stat[stat.rindex(")") + 2:].split()
            cpu = (int(fields[11]) + int(fields[12])) / ticks      # utime + stime
            out[f"{p}/{tid}"] = (role_of(comm, int(tid) == p), cpu)
    return out


def sample(cmd: list[str], interval: float, log_path: Path) -> dict:
    """Run ``cmd``; ``{"start_epoch", "samples": [[t, {thread: [role, cpu_s]}], ...], "returncode"}``."""
    ticks = os.sysconf("SC_CLK_TCK")
    start = time.time()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        samples = []
        while proc.poll() is None:
            samples.append([round(time.time() - start, 3), read_threads(proc.pid, ticks)])
            time.sleep(interval)
    return {"start_epoch": start, "samples": samples, "returncode": proc.returncode}


def bin_by_second(samples: list, bin_s: float = 1.0) -> list[dict]:
    """CPU seconds per role used in each ``bin_s`` bin: ``[{"t": bin start, role: s, ...}]``.
    A thread's CPU between two samples counts in the bin of the later one (before its first
    sample: in that sample's bin; a thread starts at zero)."""
    last: dict[str, float] = {}
    bins: dict[int, dict[str, float]] = {}
    for t, threads in samples:
        b = bins.setdefault(int(t // bin_s), {r: 0.0 for r in ROLES})
        for key, (role, cpu) in threads.items():
            b[role] += cpu - last.get(key, 0.0)
            last[key] = cpu
    n = max(bins) + 1 if bins else 0
    return [{"t": i * bin_s, **{r: round(bins.get(i, {}).get(r, 0.0), 3) for r in ROLES}} for i in range(n)]


def log_events(log_file: Path, start_epoch: float) -> list[dict]:
    """The run log's tracker lines (start, refinements, summary) and the mapping's end, as
    ``{"t": seconds since the run began, "what": text}``."""
    events = []
    if not log_file.is_file():
        return events
    for line in log_file.read_text(errors="replace").splitlines():
        m = _LOG_LINE.match(line)
        if not m:
            continue
        stamp, logger, level, text = m.groups()
        if ".trackers." not in logger and not text.startswith(("tracked ", "stages: ")):
            continue
        when = dt.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()
        events.append({"t": round(when - start_epoch, 2), "what": text[:140]})
    return events


def summarise(bins: list[dict], events: list[dict], metrics: dict) -> dict:
    """Totals per role, and the mapping period: its span, mean cores in use, and the share of
    its seconds in which the depth threads idled (< 0.1 core) while others worked."""
    end = next((e["t"] for e in events if e["what"].startswith("tracked ")), None)
    wall = metrics.get("wall_s")
    period = [end - wall, end] if end is not None and wall else None
    total = {r: round(sum(b[r] for b in bins), 2) for r in ROLES}
    out = {"cpu_s": total, "run_s": len(bins), "mapping_period_s": period,
           "realtime_factor": metrics.get("timing_ms", {}).get("realtime_factor")}
    if period:
        inside = [b for b in bins if period[0] <= b["t"] + 0.5 <= period[1]]
        used = [sum(b[r] for r in ROLES) for b in inside]
        idle_used = [u for b, u in zip(inside, used) if b["depth"] < 0.1]
        out.update(mapping_cores_mean=round(sum(used) / max(1, len(used)), 2),
                   mapping_cpu_s={r: round(sum(b[r] for b in inside), 2) for r in ROLES},
                   depth_idle_s=len(idle_used),
                   depth_idle_cores_mean=round(sum(idle_used) / max(1, len(idle_used)), 2),
                   first_depth_s=next((round(b["t"] - period[0], 1) for b in inside if b["depth"] >= 0.1), None))
    return out


def plot(bins: list[dict], events: list[dict], summary: dict, title: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [b["t"] for b in bins]
    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.stackplot(t, *[[b[r] for b in bins] for r in ROLES], labels=ROLES, step="post", alpha=0.85)
    if summary.get("mapping_period_s"):
        a, b = summary["mapping_period_s"]
        ax.axvspan(a, b, color="0.85", zorder=-1, label="mapping (wall_s)")
    for e in events:
        if not e["what"].startswith(("tracked ", "stages: ")):
            ax.axvline(e["t"], color="k", lw=0.7, ls=":")
    ax.axhline(os.cpu_count() or 2, color="r", lw=0.8, ls="--")
    ax.set_xlabel("seconds since the command started")
    ax.set_ylabel("cores in use")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render(result: dict) -> str:
    s = result["summary"]
    rows = [[f"{b['t']:.0f}", *[round(b[r], 2) for r in ROLES], round(sum(b[r] for r in ROLES), 2)]
            for b in result["bins"]]
    lines = ["Mapping period (the pipeline's `wall_s`): "
             + (f"{s['mapping_period_s'][0]:.1f}-{s['mapping_period_s'][1]:.1f} s after the command started; "
                f"real-time factor {s['realtime_factor']}; mean cores in use {s['mapping_cores_mean']}; "
                f"first depth work {s['first_depth_s']} s into it; {s['depth_idle_s']} s of it with the depth "
                f"threads idle (mean {s['depth_idle_cores_mean']} cores busy meanwhile)."
                if s.get("mapping_period_s") else "not found (no 'tracked' log line or no metrics.json)."),
             "", "CPU seconds per role, whole command / mapping period:", "",
             *markdown_table(["role", "whole command", "mapping period"],
                             [[r, s["cpu_s"][r], s.get("mapping_cpu_s", {}).get(r)] for r in ROLES]),
             "", "Events (the tracker's log lines):", "",
             *[f"- {e['t']:.1f} s: {e['what']}" for e in result["events"]],
             "", f"![CPU timeline]({result['picture']})", "", "Per second (cores in use):", "",
             *markdown_table(["s", *ROLES, "all"], rows)]
    how = (f"`python -m smapkit {' '.join(result['overrides'])}`, sampled every {result['interval_s']} s "
           f"(per-thread CPU time from /proc).")
    return report_markdown(f"CPU timeline: {result['name']}", result["meta"], how, lines, result.get("note", ""))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    overrides = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name", default="default", help="report name: cpu_timeline_<name>")
    ap.add_argument("--interval", type=float, default=0.25, help="seconds between samples")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--work", type=Path, default=None, help="run folders (default: a temporary folder)")
    add_report_options(ap, "cpu_timeline_<name>")
    a = ap.parse_args(own)
    name = f"cpu_timeline_{a.name}"
    if a.summarise:
        rewrite_report(a.summarise, a.out, name, a.note, render)
        return 0
    if not sys.platform.startswith("linux"):
        print("cpu_timeline.py reads /proc: Linux only", file=sys.stderr)
        return 2
    work = a.work or Path(tempfile.mkdtemp(prefix="smapkit_timeline_"))
    work.mkdir(parents=True, exist_ok=True)
    run_dir = work / a.name
    run_over = ["progress.enabled=false", f"hydra.run.dir={run_dir}", *overrides]
    meta = report_meta(a.note)
    got = sample([sys.executable, "-m", "smapkit", *run_over], a.interval, work / f"{a.name}.console.log")
    if got["returncode"] != 0:
        print(f"the run failed (exit {got['returncode']}); its output: {work / (a.name + '.console.log')}",
              file=sys.stderr)
        return 1
    metrics = json.loads((run_dir / "metrics.json").read_text())
    bins = bin_by_second(got["samples"])
    events = log_events(run_dir / "smapkit.log", got["start_epoch"])
    summary = summarise(bins, events, metrics)
    a.out.mkdir(parents=True, exist_ok=True)
    picture = f"{name}.png"
    plot(bins, events, summary, f"python -m smapkit {' '.join(overrides)}".strip(), a.out / picture)
    result = {"name": a.name, "meta": meta, "overrides": overrides, "interval_s": a.interval, "bins": bins,
              "events": events, "summary": summary, "picture": picture, "note": a.note}
    write_results(a.out, name, result, render(result))
    print(f"wrote {a.out / (name + '.md')}: {json.dumps(summary)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
