"""How much two depth workers buy on this machine: the default depth step in one thread, two threads and two processes.

    python benchmarks/parallel_depth.py                 # 8 steps per worker on 6 windows of room 1001
    python benchmarks/parallel_depth.py --steps 4 --note TEXT

The step is the default run's depth stage, completion (``completer=spa``) and MVS
(``mvs=spa_checked``), one torch and one OpenCV thread per worker, on the first windows of
the held-out room 1001 (ground-truth poses). Two threads are what ``pipeline.depth_workers=2``
runs; two processes (``spawn``) share no interpreter lock. A throughput of 2.0 would mean two
independent cores; less says how much the machine's two CPUs (and the interpreter lock, for
the threads) let two workers overlap. Run it on a quiet machine: the rows are side by side in
one run.

Writes ``NAME.json`` and ``NAME.md`` (``--name``, default ``parallel_depth``) into ``--out``.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import threading
import time
from pathlib import Path

from bench_common import RESULTS, markdown_table, report_markdown, report_meta, write_results

SEED = 1001


def depth_stage(windows: int):
    """``(completer, mvs, [(window, sparse depth)])`` of the default run on room 1001."""
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    from smapkit.core.interfaces import keyframe_windows
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_dataset, build_stage
    from smapkit.mapping.steps import sparse_depth_map

    cfg = compose_config(["tracker=groundtruth", f"dataset.scene_seed={SEED}", f"dataset.trajectory_seed={SEED}"])
    dataset = build_dataset(cfg)
    (_, tracker), (_, selector) = build_stage(cfg, "tracker"), build_stage(cfg, "keyframes")
    (_, completer), (_, mvs) = build_stage(cfg, "completer"), build_stage(cfg, "mvs")
    opts = cfg.pipeline
    out = []
    for window in keyframe_windows(dataset, tracker, selector):
        ref = window.reference
        out.append((window, sparse_depth_map(ref.observations, ref.camera, opts.sparse_max_depth,
                                             opts.sparse_max_reproj_error)))
        if len(out) == windows:
            break
    return completer, mvs, out


def steps(completer, mvs, windows, n: int) -> None:
    for i in range(n):
        window, sparse = windows[i % len(windows)]
        ref = window.reference
        mvs.predict(window, completer.complete(ref.image, sparse, ref.camera))


def _process(n: int, windows: int, queue) -> None:
    completer, mvs, wins = depth_stage(windows)
    steps(completer, mvs, wins, 1)          # warm
    queue.put("ready")
    queue.get()
    steps(completer, mvs, wins, n)
    queue.put("done")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=8, help="depth steps per worker")
    ap.add_argument("--windows", type=int, default=6, help="windows of room 1001 the steps cycle through")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--name", default="parallel_depth")
    ap.add_argument("--note", default="")
    args = ap.parse_args()
    meta = report_meta(args.note)
    completer, mvs, wins = depth_stage(args.windows)
    steps(completer, mvs, wins, 1)
    t0 = time.perf_counter()
    steps(completer, mvs, wins, args.steps)
    one = (time.perf_counter() - t0) / args.steps
    threads = [threading.Thread(target=steps, args=(completer, mvs, wins, args.steps)) for _ in range(2)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    two_threads = (time.perf_counter() - t0) / (2 * args.steps)
    context = mp.get_context("spawn")
    queues = [context.Queue() for _ in range(2)]
    procs = [context.Process(target=_process, args=(args.steps, args.windows, q)) for q in queues]
    for p in procs:
        p.start()
    for q in queues:
        q.get()
    t0 = time.perf_counter()
    for q in queues:
        q.put("go")
    for q in queues:
        q.get()
    two_processes = (time.perf_counter() - t0) / (2 * args.steps)
    for p in procs:
        p.join()
    rows = {"one thread": one, "two threads": two_threads, "two processes": two_processes}
    result = {**meta, "steps": args.steps, "windows": args.windows,
              "rows": {k: {"ms_per_step": round(1e3 * v, 1), "throughput": round(one / v, 3)} for k, v in rows.items()}}
    table = markdown_table(["workers", "ms per step (wall / steps)", "throughput against one thread"],
                           [[k, r["ms_per_step"], r["throughput"]] for k, r in result["rows"].items()])
    how = (f"The default depth step (completer=spa + mvs=spa_checked, one torch and one OpenCV thread each) on "
           f"{len(wins)} windows of room {SEED}, {args.steps} steps per worker; two processes share no interpreter "
           "lock; a throughput of 2.0 would be two independent cores.")
    write_results(args.out, args.name, result, report_markdown("Two depth workers on this machine", meta, how, table,
                                                                args.note))
    print("\n".join(table))


if __name__ == "__main__":
    main()
