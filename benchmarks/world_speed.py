"""Generation speed of the synthetic world: sequence mode and training mode.

Writes ``world_speed.json`` and ``world_speed.md`` into ``--out`` (default
``benchmarks/results``). Everything is rendered into a temporary folder (the cache is not
used), so the numbers are the cost of a first run.

    python benchmarks/world_speed.py [--out DIR] [--seq-seconds 5] [--train-scenes 4]
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time
from pathlib import Path

from bench_common import header, header_markdown, write_results
from smapkit.world.sequence import SequenceConfig, write_sequence
from smapkit.world.training import TrainingConfig, write_training_set


def bench_sequence(width: int, height: int, seconds: float, **kw) -> dict:
    cfg = SequenceConfig(duration_s=seconds, width=width, height=height, **kw)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        root = write_sequence(cfg, Path(tmp) / "seq")
        wall = time.perf_counter() - t0
        summary = json.loads((root / "smapkit_world.json").read_text())
    frames = summary["frames"]
    return {"mode": "sequence", "width": width, "height": height, "frames": frames,
            "options": kw, "wall_s": round(wall, 2), "fps": round(frames / wall, 2),
            "realtime_factor": round(seconds / wall, 3)}


def bench_training(scenes: int, frames: int, workers: int, width: int, height: int) -> dict:
    cfg = TrainingConfig(scenes=scenes, frames_per_scene=frames, width=width, height=height)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_training_set(Path(tmp), cfg, workers=workers)
        wall = time.perf_counter() - t0
    n = scenes * frames
    return {"mode": "training", "width": width, "height": height, "scenes": scenes,
            "frames_per_scene": frames, "workers": workers, "frames": n, "wall_s": round(wall, 2),
            "fps": round(n / wall, 2), "frames_per_hour": int(n / wall * 3600)}


def markdown(result: dict) -> str:
    lines = ["# Synthetic world generation speed", "", *header_markdown(result), "",
             "| mode | size | frames | workers | options | wall (s) | frames/s | notes |",
             "|---|---|---|---|---|---|---|---|"]
    for r in result["runs"]:
        note = (f"{r['frames_per_hour']:,} frames/hour" if r["mode"] == "training"
                else f"{r['realtime_factor']}x real time")
        opts = ", ".join(f"{k}={v}" for k, v in r.get("options", {}).items()) or "-"
        lines.append(f"| {r['mode']} | {r['width']}x{r['height']} | {r['frames']} | "
                     f"{r.get('workers', 1)} | {opts} | {r['wall_s']} | {r['fps']} | {note} |")
    lines += ["", "Sequence mode includes scene generation, trajectory, IMU, mesh and point-cloud "
              "export; training mode includes scene generation per scene."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    p.add_argument("--seq-seconds", type=float, default=5.0)
    p.add_argument("--train-scenes", type=int, default=4)
    p.add_argument("--train-frames", type=int, default=50)
    p.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 1))
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    meta = header()
    runs = [bench_sequence(512, 384, a.seq_seconds),
            bench_sequence(512, 384, a.seq_seconds, gray=True,
                           distortion=(-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)),
            bench_sequence(512, 384, min(a.seq_seconds, 2.0), motion_blur=True),
            bench_training(a.train_scenes, a.train_frames, a.workers, 256, 192)]
    result = {"benchmark": "world_speed", **meta, "runs": runs}
    write_results(a.out, "world_speed", result, markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
