"""glibc's allocator left as it is against :func:`smapkit.core.memory.keep_freed_memory`, side by side.

Each trial is a fresh process (the allocator is set once per process), the settings in turn:
``off`` (glibc as it starts), ``on`` (``keep_freed_memory()``: what a run applies with
``pipeline.keep_freed_memory=true``, the default) and ``large`` (``keep_freed_memory(large_blocks=True)``:
what ``smapkit.train`` applies), timing on one torch thread at the working size (256x192, 7 sources):

- ``check``: the photometric check of ``mvs=spa_checked`` (its band sweep), per keyframe;
- ``networks``: completion + SPA-MVSNet, BatchNorm folded and traced as the plugins run them;
- ``training step``: one SPA training step (batch 4, 3 sources) as ``smapkit.train`` runs it.

Per part: median wall ms per call and the process's user / system CPU ms and minor page faults
per call (``getrusage`` around the timed calls); the trial process's peak RSS. Fresh weights (speed does not depend on them).

    python benchmarks/allocator.py [--trials 3] [--repeats 8] [--out DIR]

Writes ``allocator.json`` and ``allocator.md``.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench_common import RESULTS, header_markdown, report_meta, write_results

PARTS = ("check", "networks", "training step")
SETTINGS = ("off", "on", "large")


def _measure(fn, repeats: int) -> dict:
    fn()
    fn()   # warm-up (and the trace, made at a signature's second call)
    walls = []
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        walls.append((time.perf_counter() - t0) * 1e3)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return {"wall_ms": statistics.median(walls), "user_ms": (r1.ru_utime - r0.ru_utime) * 1e3 / repeats,
            "sys_ms": (r1.ru_stime - r0.ru_stime) * 1e3 / repeats,
            "minor_faults": (r1.ru_minflt - r0.ru_minflt) / repeats}


def trial(setting: str, repeats: int) -> dict:
    """One process's timings of :data:`PARTS` under ``setting`` (one of :data:`SETTINGS`)."""
    import numpy as np
    import torch

    torch.set_num_threads(1)
    applied = False
    if setting != "off":
        from smapkit.core.memory import keep_freed_memory
        applied = keep_freed_memory(large_blocks=setting == "large")
    from smapkit.core.types import DepthPrior, Keyframe, KeyframeWindow, Observations, PinholeCamera
    from smapkit_plugins.networks.blocks import folded_for_inference
    from smapkit_plugins.networks.completion import CompletionNet
    from smapkit_plugins.networks.losses import mvs_loss
    from smapkit_plugins.networks.mvs import MVSNet, MVSNetConfig
    from smapkit_plugins.networks.plugins import SpaMVSConfig, refining_sweep
    from smapkit_plugins.networks.traced import TracedForInference

    w, h, sources = 256, 192, 7
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    cam = PinholeCamera(w, h, 0.61 * w, 0.61 * w, (w - 1) / 2, (h - 1) / 2)
    kfs = []
    for i in range(1 + sources):
        pose = np.eye(4)
        pose[0, 3] = 0.4 * i / sources
        kfs.append(Keyframe(i, i, i, rng.integers(0, 255, (h, w, 3), dtype=np.uint8), cam, pose, Observations.empty()))
    window = KeyframeWindow(kfs[0], tuple(kfs[1:]))
    check = refining_sweep(SpaMVSConfig().sweep, w, h, sources, "cpu")
    around = DepthPrior(depth=np.full((h, w), 2.0, np.float32))

    completion = CompletionNet().eval()
    spa_config = MVSNetConfig(volume="prior", fuse="decoder", prior_residual=True,
                              prior_feature_channels=completion.feature_channels)
    images = torch.rand(1, 1 + sources, 3, h, w)
    K = torch.eye(4)[None]
    K[0, :3, :3] = torch.tensor(cam.K, dtype=torch.float32)
    poses = torch.from_numpy(np.stack([k.world_T_cam for k in kfs])).float()[None]
    sparse = torch.zeros(1, 1, h, w)
    sparse.view(-1)[torch.randperm(h * w)[:250]] = 1.0 + 3.0 * torch.rand(250)
    fast_completion = TracedForInference(folded_for_inference(completion))
    fast_spa = TracedForInference(folded_for_inference(MVSNet(spa_config).eval()))

    def networks():
        with torch.no_grad():
            p = fast_completion(images[:, 0], sparse)
            fast_spa(images, K, poses, p.depth_b1hw, p.features)

    b, s_train = 4, 3
    batch_images = torch.rand(b, 1 + s_train, 3, h, w)
    depth = 1.0 + 3.0 * torch.rand(b, 1 + s_train, 1, h, w)
    spa_train = MVSNet(spa_config).train()

    def training_step():
        with torch.no_grad():
            p = completion(batch_images[:, 0], sparse.repeat(b, 1, 1, 1))
        out = spa_train(batch_images, K.repeat(b, 1, 1), poses[:, :1 + s_train].repeat(b, 1, 1, 1), p.depth_b1hw,
                        p.features)
        mvs_loss(out.depths, depth[:, 0], K.repeat(b, 1, 1), depth[:, 1:],
                 poses[:, :1 + s_train].repeat(b, 1, 1, 1))["loss"].backward()
        spa_train.zero_grad(set_to_none=True)

    parts = {"check": _measure(lambda: check.predict(window, around), repeats),
             "networks": _measure(networks, repeats),
             "training step": _measure(training_step, max(2, repeats // 4))}
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"setting": setting, "applied": applied, "parts": parts, "peak_rss_mb": round(peak, 1)}


def summary(trials: list[dict]) -> dict:
    """Per setting and part: the median over trials of each measure."""
    out = {}
    for setting in SETTINGS:
        runs = [t for t in trials if t["setting"] == setting]
        if not runs:
            continue
        out[setting] = {part: {k: round(statistics.median(r["parts"][part][k] for r in runs), 1)
                               for k in ("wall_ms", "user_ms", "sys_ms", "minor_faults")} for part in PARTS}
        out[setting]["peak_rss_mb"] = round(statistics.median(r["peak_rss_mb"] for r in runs), 1)
    return out


def markdown(res: dict) -> str:
    s = res["summary"]
    settings = [k for k in SETTINGS if k in s]
    lines = ["# Allocator: freed memory kept or given back", "", *header_markdown(res), "",
             f"{res['trials']} trials per setting, the settings in turn, each a fresh process, one torch thread, "
             "256x192, 7 sources (the training step: batch 4, 3 sources). Per call: median wall ms, and the "
             "process's user / system CPU ms and minor page faults (medians over the trials). `off`: glibc as it "
             "starts (freed blocks above its adaptive mmap threshold, and the heap's top beyond twice it, go back "
             "to the kernel); `on`: `smapkit.core.memory.keep_freed_memory()` (blocks up to 32 MiB from a heap, "
             "trimmed above 1 GiB; what `pipeline.keep_freed_memory=true`, the default, applies); `large`: "
             "`keep_freed_memory(large_blocks=True)` (no block mapped at all; what `smapkit.train` applies).", "",
             "| part | " + " | ".join(f"{m} {k}" for m in ("wall ms", "user ms", "sys ms", "faults") for k in settings) + " |",
             "|---|" + "---|" * (4 * len(settings))]
    for part in PARTS:
        cells = [f"{s[k][part][m]:.0f}" if m == "minor_faults" else f"{s[k][part][m]}"
                 for m in ("wall_ms", "user_ms", "sys_ms", "minor_faults") for k in settings]
        lines.append(f"| {part} | " + " | ".join(cells) + " |")
    lines += ["", "Peak RSS of a trial process (all three parts): "
              + ", ".join(f"{s[k]['peak_rss_mb']} MB {k}" for k in settings) + "."]
    if res.get("note"):
        lines += ["", res["note"]]
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=3, help="processes per setting (alternating)")
    p.add_argument("--repeats", type=int, default=8, help="timed calls per part and process")
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--note", default="", help="a paragraph appended to the report")
    p.add_argument("--trial", choices=SETTINGS, help=argparse.SUPPRESS)   # one process's part
    a = p.parse_args()
    if a.trial:
        print(json.dumps(trial(a.trial, a.repeats)))
        return 0
    trials = []
    for i in range(a.trials):
        for setting in SETTINGS:
            done = subprocess.run([sys.executable, __file__, "--trial", setting, "--repeats", str(a.repeats)],
                                  capture_output=True, text=True, check=True)
            trials.append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(f"trial {i + 1}/{a.trials} {setting}: "
                  + ", ".join(f"{k} {v['wall_ms']:.0f} ms" for k, v in trials[-1]["parts"].items()), flush=True)
    res = report_meta(a.note) | {"trials": a.trials, "repeats": a.repeats, "runs": trials, "summary": summary(trials),
                      "note": a.note}
    write_results(a.out, "allocator", res, markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
