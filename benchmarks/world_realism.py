"""Realism of the synthetic world: image statistics of synthetic vs real frames.

Measures every frame at 320 px width in grayscale (see :mod:`smapkit.world.image_stats`):
radially averaged power-spectrum slope, mean gradient magnitude, share of flat pixels and
FAST corners per 10k pixels. Real frames: all of ``../shared/data/euroc_v101_micro`` cam0
and ``../shared/data/hololens_office`` images. Synthetic frames: ``--scenes`` held-out scenes
(seeds from ``--seed0``; the world was tuned on seeds 0-11, see ``TUNED_SEEDS``) with
``--views`` random views each (free-space eye looking at a random object), rendered with the
default photometric model (noise and exposure jitter on). Sequence frames: every
``--seq-stride``-th frame of the default sequences (``SequenceConfig`` defaults: 512x384,
EuRoC-like intrinsics, smooth photometric drift) of ``--seq-scenes`` held-out scene seeds
(from ``--seed0``) at easy and medium difficulty, trajectory seed 0: the frames the pipeline sees.

Writes ``world_realism.json``, ``world_realism.md`` and ``world_realism_sheet.png`` (real frames
on the top row, random synthetic views below, sequence frames on the last row) into
``--out`` (default ``benchmarks/results``).

    python benchmarks/world_realism.py [--out DIR] [--scenes 8] [--views 6] [--seq-scenes 2]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import cv2
import numpy as np

from smapkit.core.types import PinholeCamera
from smapkit.world import image_stats
from smapkit.world.render import Renderer
from smapkit.world.render import PhotometricConfig, PhotometricDrift
from smapkit.world.scene import generate_scene
from smapkit.world.sequence import SequenceConfig, sequence_camera
from smapkit.world.trajectory import TrajectoryConfig, make_trajectory
from smapkit.world.views import sample_view

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
TUNED_SEEDS = tuple(range(12))
CAMERA = PinholeCamera(512, 384, 400.0, 400.0, 255.5, 191.5)  # HFOV 65 deg, between EuRoC and HoloLens


def real_frames() -> dict[str, list[Path]]:
    return {"euroc_v101_cam0": sorted((SHARED / "euroc_v101_micro/mav0/cam0/data").glob("*.png")),
            "hololens_office": sorted((SHARED / "hololens_office/images").glob("*.png"))}


def load_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileNotFoundError(path)
    return img if img.ndim == 2 else img[..., ::-1]


def synthetic_frames(seeds, views: int):
    """Yields (seed, view, rgb, seconds to render RGB + depth, seconds to render depth only)."""
    for seed in seeds:
        scene = generate_scene(seed)
        renderer = Renderer(scene)
        rng = np.random.default_rng([seed, 99])
        for v in range(views):
            pose = sample_view(scene, rng)
            t0 = time.perf_counter()
            rgb, _ = renderer.render(CAMERA, pose, rng)
            t1 = time.perf_counter()
            renderer.render_depth(CAMERA, pose)
            yield seed, v, rgb, t1 - t0, time.perf_counter() - t1


def sequence_frames(scene_seeds, difficulties=("easy", "medium"), trajectory_seed: int = 0, stride: int = 10):
    """Frames of default sequences (as :mod:`smapkit.world.sequence` renders them: sequence
    camera, smooth photometric drift, same rng seeds), every ``stride``-th frame.

    Yields (scene seed, difficulty, frame index, rgb)."""
    for seed in scene_seeds:
        scene = generate_scene(seed)
        for difficulty in difficulties:
            cfg = SequenceConfig(scene_seed=seed, trajectory_seed=trajectory_seed, difficulty=difficulty)
            traj = make_trajectory(scene, TrajectoryConfig(difficulty=difficulty, duration_s=cfg.duration_s),
                                   seed=cfg.trajectory_seed)
            camera = sequence_camera(cfg).undistorted()
            photometric = PhotometricConfig(motion_blur=cfg.motion_blur)
            renderer = Renderer(scene, photometric)
            rng = np.random.default_rng([seed, cfg.trajectory_seed, 2])
            drift = PhotometricDrift(photometric, np.random.default_rng([seed, cfg.trajectory_seed, 4]))
            n_frames = int(np.floor(cfg.duration_s * cfg.fps + 1e-9))
            for i in range(n_frames):
                t = i / cfg.fps
                if i % stride:
                    continue
                rgb, _ = renderer.render(camera, traj.camera_pose(t), rng=rng, drift=drift(t))
                yield seed, difficulty, i, rgb


def summarise(values: np.ndarray) -> dict:
    q = np.percentile(values, [0, 10, 50, 90, 100])
    return {"n": int(values.size), "min": q[0], "p10": q[1], "median": q[2], "p90": q[3], "max": q[4],
            "mean": float(values.mean())}


def _tile(img: np.ndarray, w: int = 200) -> np.ndarray:
    """A w x (3/4 w) thumbnail (cropped or black-padded to 4:3)."""
    rgb = np.repeat(img[..., None], 3, 2) if img.ndim == 2 else img
    h = int(round(rgb.shape[0] * w / rgb.shape[1]))
    t = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    th = w * 3 // 4
    out = np.zeros((th, w, 3), np.uint8)
    out[: min(th, h)] = t[:th]
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--views", type=int, default=6)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--seq-scenes", type=int, default=2)
    ap.add_argument("--seq-stride", type=int, default=10)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    per_frame: dict[str, list[dict]] = {}
    sheet_real = []
    for name, paths in real_frames().items():
        if not paths:
            print(f"skipping {name}: no frames under {SHARED}")
            continue
        per_frame[name] = [image_stats.frame_stats(load_rgb(p)) for p in paths]
        sheet_real += [_tile(load_rgb(paths[i])) for i in np.linspace(0, len(paths) - 1, 3).astype(int)]
    real_all = [s for k in per_frame for s in per_frame[k]]  # (before the synthetic sets are added)
    if not real_all:
        ap.error(f"no real frames under {SHARED}: the comparison needs ../shared/data")

    seeds = list(range(args.seed0, args.seed0 + args.scenes))
    if set(seeds) & set(TUNED_SEEDS):
        ap.error(f"--seed0 must give held-out seeds (the world was tuned on {TUNED_SEEDS[0]}-{TUNED_SEEDS[-1]})")
    synth, times, depth_times, sheet_syn = [], [], [], []
    for seed, v, rgb, dt, dt_depth in synthetic_frames(seeds, args.views):
        synth.append(image_stats.frame_stats(rgb))
        times.append(dt)
        depth_times.append(dt_depth)
        if v < 2 and len(sheet_syn) < 12:
            sheet_syn.append(_tile(rgb))
    per_frame["synthetic"] = synth
    seq_seeds = seeds[:args.seq_scenes]
    seq, sheet_seq = [], []
    for seed, difficulty, i, rgb in sequence_frames(seq_seeds, stride=args.seq_stride):
        seq.append(image_stats.frame_stats(rgb))
        if i % 100 == 0 and len(sheet_seq) < 6:
            sheet_seq.append(_tile(rgb))
    per_frame["sequences"] = seq

    result = {"analysis_width": image_stats.ANALYSIS_WIDTH, "slope_band_cycles_per_px": image_stats.SLOPE_BAND,
              "flat_threshold": image_stats.FLAT_THRESHOLD, "fast_threshold": image_stats.FAST_THRESHOLD,
              "synthetic_seeds": seeds, "tuned_seeds": list(TUNED_SEEDS), "views_per_scene": args.views,
              "sequence_scene_seeds": seq_seeds, "sequence_difficulties": ["easy", "medium"],
              "sequence_trajectory_seed": 0, "sequence_frame_stride": args.seq_stride,
              "camera": {"width": CAMERA.width, "height": CAMERA.height, "fx": CAMERA.fx},
              "render_s_mean": float(np.mean(times)), "render_s_median": float(np.median(times)),
              "render_depth_s_median": float(np.median(depth_times)), "cpu_count": os.cpu_count(),
              "machine": platform.processor() or platform.machine(), "stats": {}}
    md = ["# Synthetic world realism: image statistics vs real frames", "",
          f"Grayscale at {image_stats.ANALYSIS_WIDTH} px width. Spectrum slope: log-log fit of the radially "
          f"averaged power spectrum over {image_stats.SLOPE_BAND[0]}-{image_stats.SLOPE_BAND[1]} cycles/px "
          f"(Hann window). Flat: |grad| < {image_stats.FLAT_THRESHOLD} grey levels/px (central differences). "
          f"FAST-9 threshold {image_stats.FAST_THRESHOLD}, non-max suppression.", "",
          f"Real: {', '.join(f'{k} ({len(v)} frames)' for k, v in per_frame.items() if k not in ('synthetic', 'sequences'))}. "
          f"Synthetic: {len(synth)} frames, {args.views} random views in each of {len(seeds)} held-out scenes "
          f"(seeds {seeds[0]}-{seeds[-1]}; tuned on seeds {TUNED_SEEDS[0]}-{TUNED_SEEDS[-1]}), "
          f"{CAMERA.width}x{CAMERA.height} RGB, noise and exposure jitter on. "
          f"Sequences: {len(seq)} frames, every {args.seq_stride}th frame of the default sequences "
          f"(SequenceConfig: 512x384, EuRoC-like intrinsics, photometric drift) of scene seeds "
          f"{', '.join(map(str, seq_seeds))} x easy/medium, trajectory seed 0. "
          f"Render time per frame on {os.cpu_count()} CPU cores (shadows on): median {np.median(times) * 1e3:.0f} ms "
          f"RGB + depth, {np.median(depth_times) * 1e3:.0f} ms depth only.", "",
          "| statistic | real min | real p10 | real median | real p90 | real max | synth min | synth p10 | "
          "synth median | synth p90 | synth max | synth frames inside real [min, max] | synth median inside real [p10, p90] | "
          "seq min | seq median | seq max | seq frames inside real [min, max] | seq median inside real [p10, p90] |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for stat in image_stats.STAT_NAMES:
        r = np.array([s[stat] for s in real_all])
        y = np.array([s[stat] for s in synth])
        q = np.array([s[stat] for s in seq])
        rs, ys, qs = summarise(r), summarise(y), summarise(q)
        inside = float(np.mean((y >= rs["min"]) & (y <= rs["max"])))
        med_ok = bool(rs["p10"] <= ys["median"] <= rs["p90"])
        q_inside = float(np.mean((q >= rs["min"]) & (q <= rs["max"])))
        q_med_ok = bool(rs["p10"] <= qs["median"] <= rs["p90"])
        per_set = {k: summarise(np.array([s[stat] for s in v])) for k, v in per_frame.items()}
        result["stats"][stat] = {"real": rs, "synthetic": ys, "per_set": per_set,
                                 "synthetic_share_inside_real_range": inside,
                                 "synthetic_median_inside_real_p10_p90": med_ok, "sequences": qs,
                                 "sequences_share_inside_real_range": q_inside,
                                 "sequences_median_inside_real_p10_p90": q_med_ok}
        f = (lambda x: f"{x:.3f}") if stat in ("spectrum_slope", "flat_share") else (lambda x: f"{x:.1f}")
        md.append(f"| {stat} | {f(rs['min'])} | {f(rs['p10'])} | {f(rs['median'])} | {f(rs['p90'])} | {f(rs['max'])} | "
                  f"{f(ys['min'])} | {f(ys['p10'])} | {f(ys['median'])} | {f(ys['p90'])} | {f(ys['max'])} | "
                  f"{inside * 100:.0f}% | {'yes' if med_ok else 'no'} | {f(qs['min'])} | {f(qs['median'])} | "
                  f"{f(qs['max'])} | {q_inside * 100:.0f}% | {'yes' if q_med_ok else 'no'} |")
    md += ["", "Per data set (median [min, max]):", "", "| statistic | " + " | ".join(per_frame) + " |",
           "|---|" + "---|" * len(per_frame)]
    for stat in image_stats.STAT_NAMES:
        cells = [f"{d['median']:.2f} [{d['min']:.2f}, {d['max']:.2f}]" for d in result["stats"][stat]["per_set"].values()]
        md.append(f"| {stat} | " + " | ".join(cells) + " |")
    md += ["", "Contact sheet: real frames (top row), random synthetic views, sequence frames (last row).", "",
           "![contact sheet](world_realism_sheet.png)", ""]

    rows = [np.concatenate(sheet_real[:6], 1)] if sheet_real else []
    for i in range(0, len(sheet_syn) - 5, 6):
        rows.append(np.concatenate(sheet_syn[i:i + 6], 1))
    if sheet_seq:
        rows.append(np.concatenate(sheet_seq, 1))
    if rows:
        w = max(r.shape[1] for r in rows)
        rows = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0))) for r in rows]
        cv2.imwrite(str(args.out / "world_realism_sheet.png"), np.concatenate(rows, 0)[..., ::-1],
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
    (args.out / "world_realism.json").write_text(json.dumps(result, indent=1, default=float))
    (args.out / "world_realism.md").write_text("\n".join(md))
    print("\n".join(md))
    return result


if __name__ == "__main__":
    main()
