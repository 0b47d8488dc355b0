"""Where the time of a mapping run goes: a sampling profile of ``python -m smapkit`` with py-spy.

    pip install -e ".[bench]"                     # py-spy
    python benchmarks/profile_run.py                  # the default run on ground-truth poses; writes results/profile.{json,md}
    python benchmarks/profile_run.py --rows default,vio   # and a second row with tracker=gtsam_vio (the shipped default)
    python benchmarks/profile_run.py --from-raw RAW.txt [RAW2.txt ...]   # summarise dumps again

Each row runs the CLI as a user does, spawned under ``py-spy record --format raw --threads
--rate R --nonblocking -- python -m smapkit ...`` (spawn mode: py-spy starts the process, so no
ptrace of a running process is needed; ``--nonblocking`` never pauses it). py-spy leaves out
samples of idle threads (sleeping in a queue, a lock or waiting for the GIL), so the samples of
a thread are its time on a CPU: ``samples / rate`` is CPU seconds.

The collapsed stacks are aggregated here (the raw dumps stay in ``--work``, out of git):

- per thread (``MainThread`` = tracking, ``smapkit-depth``, ``smapkit-fusion``);
- per stage, from the outermost pipeline step in the stack: ``tracking`` (``_track``),
  ``depth`` (``_dense_depth``: selection, sparse depth, completion, MVS, from the plugin method
  the step calls), ``fusion`` (``_fuse``: integrate, keyframe files, checkpoints), ``meshing``
  (``extract_mesh`` in ``_fuse`` and the final mesh in ``_finish``) and ``main`` (everything
  else: imports and building the stages, reading frames from the dataset, scoring, outputs);
- within each stage the top functions by inclusive share (the stage's own scaffolding left
  out) and by self share (the leaf Python frame: a C call such as a torch convolution or an
  Open3D integration counts to the Python line that made it).

Writes ``profile.json`` and ``profile.md`` into ``--out`` (default ``benchmarks/results``).
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from bench_common import (RESULTS, add_report_options, header_markdown, markdown_table, report_meta,
                          rewrite_report, write_results)

ROWS = {"default": ["tracker=groundtruth"], "vio": ["+tracker=gtsam_vio"]}   # "default": as profile.md was measured
STAGES = ("tracking", "depth", "fusion", "meshing", "main")

# the outermost pipeline step in a stack names its stage: (function, file suffix) -> stage
STEP_FRAMES = {("_track", "mapping/steps.py"): "tracking",
               ("_dense_depth", "mapping/steps.py"): "depth",
               ("_fuse", "mapping/steps.py"): "fusion",
               ("_finish", "mapping/pipeline.py"): "meshing"}
# inside a step, the plugin method it calls (the frame below steps.py's lambda) names the part
PART_OF_METHOD = {"track": "tracker", "select": "selection", "complete": "completion", "predict": "mvs",
                  "integrate": "integrate", "extract_mesh": "meshing"}
# main-thread work outside the steps, by the outermost of these frames
MAIN_PARTS = {"_frames": "frame reading", "build_stage": "building stages", "_render_fused_depth": "fused depth",
              "score": "scoring", "write_run_exports": "exports", "write_mesh_ply": "outputs",
              "write_tum_trajectory": "outputs", "write_metrics_json": "outputs", "write_keyframe": "keyframe files",
              "run_observers": "observers", "_find_and_load": "imports"}
# frames that only carry a step (left out of the inclusive tables)
SCAFFOLD = {"_call", "<lambda>", "time", "__enter__", "__exit__", "loop", "run", "_bootstrap",
            "_bootstrap_inner", "_worker", "_run_parallel", "_run_sequential", "inner"}

_LINE = re.compile(r"^thread \((?P<tid>\w+)\)(?::\s(?P<name>[^;]*))?(?P<stack>(?:;.*)?)\s(?P<count>\d+)$")
_FRAME = re.compile(r"^(?P<func>.*?) \((?P<file>.*?)(?::\d+)?\)$")


def parse_raw(text: str) -> list[tuple[str, list[tuple[str, str]], int]]:
    """py-spy's ``--format raw --threads`` lines -> ``(thread name, [(function, file)] root first, samples)``.

    A thread's name is given on the lines sampled after ``threading`` named it; earlier lines
    of the same id take it too."""
    rows, names = [], {}
    for line in text.splitlines():
        m = _LINE.match(line.strip())
        if not m:
            continue
        tid = m["tid"]
        if m["name"]:
            names[tid] = m["name"]
        frames = []
        for part in m["stack"].split(";")[1:]:
            f = _FRAME.match(part)
            frames.append((f["func"], f["file"]) if f else (part, ""))
        rows.append((tid, frames, int(m["count"])))
    return [(names.get(tid, f"thread {tid}"), frames, n) for tid, frames, n in rows]


def bare(func: str) -> str:
    """``StageSteps._dense_depth.<locals>.<lambda>`` -> ``<lambda>`` (py-spy gives qualified names)."""
    return func.rsplit(".", 1)[-1]


def short(frame: tuple[str, str]) -> str:
    func, path = frame
    return f"{func} ({path})" if path else func    # py-spy gives paths relative to sys.path


def classify(frames: list[tuple[str, str]]) -> tuple[str, str, int]:
    """``(stage, part, index of the stage's first own frame)`` of one stack (root first)."""
    frames = [(bare(func), path) for func, path in frames]
    for i, (func, path) in enumerate(frames):
        stage = STEP_FRAMES.get((func, "/".join(Path(path).parts[-2:])))
        if stage is None:
            continue
        part = "other"
        for j in range(i + 1, len(frames)):
            func_j, path_j = frames[j]
            if func_j == "<lambda>" and path_j.endswith("mapping/steps.py") and j + 1 < len(frames):
                part = PART_OF_METHOD.get(frames[j + 1][0], frames[j + 1][0])
                break
            if func_j == "sparse_depth_map":
                part = "sparse depth"
                break
            if func_j in ("extract_mesh", "canonical_mesh"):
                part = "meshing"
                break
            if func_j == "write_keyframe":
                part = "keyframe files"
                break
            if func_j == "on_checkpoint" or func_j == "__call__" and "resume" in path_j:
                part = "checkpoint"
                break
        if stage == "fusion" and part == "meshing":
            stage = "meshing"      # observers' meshes every pipeline.mesh_every fusions
        return stage, part, i + 1
    for i, (func, _) in enumerate(frames):
        if func in MAIN_PARTS:
            return "main", MAIN_PARTS[func], i + 1
    return "main", "other", 0


def aggregate(rows, rate: float, top: int = 8) -> dict:
    """Shares (percent of all samples) per thread, stage and part, and each stage's top functions."""
    total = sum(n for _, _, n in rows) or 1
    threads, stages, parts = Counter(), Counter(), defaultdict(Counter)
    inclusive, own = defaultdict(Counter), defaultdict(Counter)
    threads_of = defaultdict(Counter)
    for thread, frames, n in rows:
        threads[thread] += n
        stage, part, start = classify(frames)
        stages[stage] += n
        parts[stage][part] += n
        threads_of[stage][thread] += n
        below = frames[start:]
        for key in {short(f) for f in below if bare(f[0]) not in SCAFFOLD}:
            inclusive[stage][key] += n
        if frames:
            own[stage][short(frames[-1])] += n

    def pct(n):
        return round(100.0 * n / total, 2)

    out = {"samples": total, "rate_hz": rate, "cpu_s": round(total / rate, 1),
           "threads": {t: pct(n) for t, n in threads.most_common()},
           "stages": {}}
    for stage in STAGES:
        n = stages.get(stage, 0)
        out["stages"][stage] = {
            "share": pct(n), "cpu_s": round(n / rate, 1),
            "threads": {t: pct(k) for t, k in threads_of[stage].most_common()},
            "parts": {p: pct(k) for p, k in parts[stage].most_common()},
            "inclusive": [[f, pct(k)] for f, k in inclusive[stage].most_common(top)],
            "self": [[f, pct(k)] for f, k in own[stage].most_common(top)]}
    return out


def profile_row(name: str, overrides: list[str], work: Path, rate: int, timeout_s: float, top: int) -> dict:
    """Run one row under py-spy; its raw dump, run folder and ``metrics.json`` stay in ``work``."""
    spy = shutil.which("py-spy")
    if spy is None:
        raise SystemExit("py-spy is not installed: pip install -e '.[bench]' (or pip install py-spy)")
    run_dir, raw = work / name, work / f"{name}.raw.txt"
    cmd = [spy, "record", "--format", "raw", "--threads", "--rate", str(rate), "--nonblocking",
           "-o", str(raw), "--", sys.executable, "-m", "smapkit", *overrides, f"hydra.run.dir={run_dir}"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0 or not raw.is_file():
        raise SystemExit(f"row {name}: py-spy or the run failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    out = aggregate(parse_raw(raw.read_text()), rate, top)
    out.update({"row": name, "overrides": overrides, "process_wall_s": round(elapsed, 1),
                "raw": str(raw), "run_dir": str(run_dir),
                "run": {k: metrics.get(k) for k in ("frames", "keyframes", "mapped_keyframes", "wall_s", "timing_ms")}
                | {"mesh_fscore": (metrics.get("mesh") or {}).get("fscore")}})
    return out


def dominates(row: dict, n: int = 4) -> str:
    """The stages by share, and the ``n`` largest self entries over all stages, in words."""
    stages = sorted(row["stages"].items(), key=lambda kv: -kv[1]["share"])
    leaves = sorted(((f, x, s) for s, v in row["stages"].items() for f, x in v["self"]), key=lambda t: -t[1])[:n]
    return (", ".join(f"{s} {v['share']} %" for s, v in stages if v["share"]) + "; largest self time: "
            + ", ".join(f"`{f}` {x} % ({s})" for f, x, s in leaves) + ".")


def markdown(meta: dict, rows: list[dict], note: str = "") -> str:
    lines = ["# Profile of a mapping run (py-spy)", "", *header_markdown(meta),
             f"CPU model: {meta['cpu_model']}; `nproc` {meta['nproc']}.", "",
             "Samples are py-spy's of threads on a CPU (idle threads, waiting for a queue, a lock or the GIL, "
             "are not sampled), so shares are of the process's CPU time and `samples / rate` is CPU seconds. "
             "Shares are percent of all samples of the row. Self time of a Python line that calls C (a torch "
             "convolution, an Open3D integration, a cv2 call) is that C call's time. Raw dumps are in the "
             "run's work folder, not in git.", ""]
    for r in rows:
        run = r["run"]
        t = run.get("timing_ms") or {}
        lines += [f"## Row `{r['row']}`: `python -m smapkit {' '.join(r['overrides'])}`", "",
                  f"{r['samples']} samples at {r['rate_hz']} Hz = {r['cpu_s']} CPU s in {r['process_wall_s']} s "
                  f"of process wall time (startup and scoring included); pipeline wall {run.get('wall_s')} s, "
                  f"{run.get('frames')} frames, {run.get('mapped_keyframes')}/{run.get('keyframes')} keyframes "
                  f"mapped, real-time factor {t.get('realtime_factor')} under the profiler; per keyframe ms "
                  f"(metrics.json): completion {t.get('completion')}, MVS {t.get('mvs')}, fusion {t.get('fusion')}, "
                  f"meshing {t.get('meshing')} per extraction; mesh F {run.get('mesh_fscore')}.", "",
                  "Threads: " + ", ".join(f"`{k}` {v} %" for k, v in r["threads"].items()), "",
                  "Dominates: " + dominates(r), "",
                  *markdown_table(["stage", "share %", "CPU s", "parts (share %)", "threads (share %)"],
                                  [[s, v["share"], v["cpu_s"],
                                    ", ".join(f"{p} {x}" for p, x in v["parts"].items()),
                                    ", ".join(f"{p} {x}" for p, x in v["threads"].items())]
                                   for s, v in r["stages"].items()]), ""]
        for stage, v in r["stages"].items():
            if not v["share"]:
                continue
            n = max(len(v["inclusive"]), len(v["self"]))
            pad = lambda xs: xs + [["", None]] * (n - len(xs))  # noqa: E731
            lines += [f"### `{r['row']}` / {stage} ({v['share']} % of samples)", "",
                      *markdown_table(["inclusive", "%", "self", "%"],
                                      [[a[0] and f"`{a[0]}`", a[1], b[0] and f"`{b[0]}`", b[1]]
                                       for a, b in zip(pad(v["inclusive"]), pad(v["self"]))]), ""]
    if note:
        lines += ["## Reading", "", note, ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="default", help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--rate", type=int, default=50, help="samples per second (py-spy --rate)")
    ap.add_argument("--top", type=int, default=8, help="functions per stage and table")
    ap.add_argument("--work", type=Path, default=None, help="run folders and raw dumps (default: a temporary folder, kept)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per row")
    ap.add_argument("--from-raw", type=Path, nargs="+", default=None,
                    help="summarise these raw dumps (row name: file name before '.raw') instead of running")
    add_report_options(ap, "profile")
    args = ap.parse_args()
    if args.summarise:
        rewrite_report(args.summarise, args.out, "profile", args.note,
                       lambda saved: markdown(saved, saved["rows"], args.note))
        return
    meta = report_meta(args.note)
    if args.from_raw:
        rows = []
        for raw in args.from_raw:
            row = aggregate(parse_raw(raw.read_text()), args.rate, args.top)
            name = raw.name.split(".raw")[0]
            row.update({"row": name, "overrides": ROWS.get(name, []), "process_wall_s": None, "raw": str(raw),
                        "run": {}})
            metrics = raw.parent / name / "metrics.json"
            if metrics.is_file():
                m = json.loads(metrics.read_text())
                row["run"] = {k: m.get(k) for k in ("frames", "keyframes", "mapped_keyframes", "wall_s", "timing_ms")} \
                    | {"mesh_fscore": (m.get("mesh") or {}).get("fscore")}
            rows.append(row)
    else:
        work = args.work or Path(tempfile.mkdtemp(prefix="smapkit_profile_"))
        work.mkdir(parents=True, exist_ok=True)
        rows = []
        for name in args.rows.split(","):
            if name not in ROWS:
                raise SystemExit(f"unknown row {name!r}; rows: {', '.join(ROWS)}")
            print(f"profiling row {name} (raw dump and run folder in {work})", flush=True)
            rows.append(profile_row(name, ROWS[name], work, args.rate, args.timeout_s, args.top))
    json_path, md_path = write_results(args.out, "profile", {**meta, "rows": rows, "note": args.note},
                                     markdown(meta, rows, args.note))
    print(f"wrote {md_path} and {json_path}")


if __name__ == "__main__":
    main()
