"""Accuracy and speed of ``tracker=gtsam_vio`` and ``tracker=gtsam_vo`` on held-out synthetic sequences.

    python benchmarks/vio.py            # the issue's table: 3 scenes x 3 difficulties x {plain, blur+distortion}, 60 s
    python benchmarks/vio.py --quick    # 1 scene per difficulty, plain, 20 s
    python benchmarks/vio.py --memory   # gtsam_vio's memory over a 10-minute sequence (vio_memory.json/.md)

Sequences: smapkit's world at 752x480 gray (EuRoC's camera), IMU noise on, scene and trajectory
seeds ``HELD_OUT`` (never used for tuning: the trackers were tuned on scene 0, trajectory 0, the
default sequence). Per run: ATE RMSE after SE3 alignment over the frames reported ``ok``
(``gtsam_vo``: Sim3), the scale error (Sim3 scale - 1), the frame of initialisation, the longest
stretch not ok after it, frontend ms per frame, backend ms per keyframe, and for the map
keyframes the sparse points that pass the paper's filter (depth <= 5 m, reprojection <= 2 px)
with their depth error against the rendered depth, beside ``tracker=groundtruth``'s simulated
points. Writes ``benchmarks/results/vio[_quick].json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from bench_common import progress, track

ROOT = Path(__file__).resolve().parents[1]
HELD_OUT = [(101, 101), (102, 102), (103, 103)]          # (scene_seed, trajectory_seed)
DISTORTION = "-0.2834 0.0740 0.0002 0.00002"            # EuRoC cam0's radial-tangential
DEFAULT_TRACKERS = "gtsam_vio,gtsam_vo,groundtruth"


def run_tracker(name: str, frames, rig, gt, config=None) -> dict:
    """One tracker over ``frames``; ``config``: its config object (default: the plugin's defaults)."""
    from smapkit.evaluation.trajectory import align_trajectories, ate_from_alignment
    from smapkit.core.interfaces import KeyframeMap
    from smapkit.core.registry import default_registry
    from smapkit.core.types import per_frame

    reg = default_registry()
    spec = reg.get("tracker", name)
    tracker = reg.build("tracker", name, spec.config() if config is None else config)
    kmap = KeyframeMap()
    tracker.start(rig, kmap)
    results, wall = [], []
    for f in frames:
        t0 = time.perf_counter()
        results.append(tracker.track(f))
        wall.append(time.perf_counter() - t0)
    flushed = list(tracker.flush()) if hasattr(tracker, "flush") else []   # as the pipeline applies them
    tracker.finish()
    final = per_frame(results + flushed)   # a frame recovered later counts with its recovered pose
    ts = np.asarray([r.timestamp_ns for r in final], np.int64)
    poses, ok = np.stack([r.world_T_cam for r in final]), np.asarray([r.ok for r in final])
    out = {"tracker": name, "frames": len(ts), "frames_ok": int(ok.sum()),
           "frames_recovered": sum(len(r.recovered) for r in results) + len(flushed),
           "track_ms_mean": round(1e3 * float(np.mean(wall)), 2)}
    stats = tracker.stats() if hasattr(tracker, "stats") else {}
    timing = tracker.stage_timing_ms() if hasattr(tracker, "stage_timing_ms") else {}
    out.update({"frontend_ms": round(timing.get("frontend", np.nan), 2),
                "backend_ms_per_kf": round(timing.get("backend", np.nan), 2),
                "init_ms_per_attempt": round(timing.get("initialisation", np.nan), 1),
                "initialised_at_frame": stats.get("initialised_at_frame"),
                "reinitialisations": stats.get("reinitialisations")})
    init = int(np.argmax(ok)) if ok.any() else len(ok)
    longest, run = 0, 0
    for flag in ok[init:]:
        run = 0 if flag else run + 1
        longest = max(longest, run)
    dt = float(np.median(np.diff(ts))) * 1e-9 if len(ts) > 1 else 0.05
    out["longest_not_ok_s"] = round(longest * dt, 2)
    if ok.sum() >= 10:
        align = getattr(tracker, "trajectory_align", "se3")
        al = align_trajectories(ts[ok], poses[ok], gt[0], gt[1], align, 0.01)
        out["ate_rmse_m"] = round(ate_from_alignment(al, poses[ok], gt[1])["ate_rmse_m"], 4)
        out["align"] = align
        sim = align_trajectories(ts[ok], poses[ok], gt[0], gt[1], "sim3", 0.01)
        out["scale_error"] = round(abs(1.0 / sim.scale - 1.0) if align == "se3" else float("nan"), 4)
    out.update(sparse_point_stats(kmap, {f.index: f.gt_depth for f in frames}))
    return out


def current_rss_mb() -> float:
    """Resident memory of this process now (Linux ``/proc``; the peak where it is absent)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def memory_run(duration: float, width: int, height: int, every_s: float = 30.0) -> dict:
    """``gtsam_vio`` on one long held-out sequence, streamed as the pipeline streams it: the
    map keeps every keyframe, and images older than the penalty selector's history are
    released as the pipeline releases them. Samples the process's resident memory, the map's
    keyframe count and the bytes of arrays it still holds every ``every_s`` seconds of sensor time."""
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset
    from smapkit.core.interfaces import KeyframeMap
    from smapkit.core.registry import default_registry

    scene, traj = HELD_OUT[0]
    ds = SyntheticDataset(SyntheticConfig(scene_seed=scene, trajectory_seed=traj, difficulty="medium",
                                          duration_s=duration, width=width, height=height, gray=True, imu_noise=True))
    reg = default_registry()
    tracker = reg.build("tracker", "gtsam_vio", reg.get("tracker", "gtsam_vio").config())
    history = reg.build("keyframes", "penalty", reg.get("keyframes", "penalty").config()).history
    kmap = KeyframeMap()
    tracker.start(ds.rig, kmap)
    samples, start_ns, next_s, ok, base = [], None, 0.0, 0, None
    for frame in track(ds, "memory run", "frame"):
        if start_ns is None:           # the sequence is rendered (or read from the cache) by now
            start_ns, base = frame.timestamp_ns, current_rss_mb()
        r = tracker.track(frame)
        ok += bool(r.ok)
        for keyframe in r.keyframes():
            kmap.release_before(keyframe.keyframe_id, history)
        t = (frame.timestamp_ns - start_ns) * 1e-9
        if t >= next_s:
            held = sum(a.nbytes for kid in kmap.ids() for a in _arrays(kmap.get(kid)))
            backend = getattr(tracker, "backend", None)   # the window's size: bounded while the map grows
            samples.append({"t_s": round(t, 1), "rss_mb": round(current_rss_mb(), 1), "map_keyframes": len(kmap),
                            "map_images_held": kmap.images_held(), "map_arrays_mb": round(held / 2 ** 20, 2),
                            "factor_slots": backend.smoother.getFactors().size() if backend is not None else None,
                            "window_landmarks": len(backend.landmarks) if backend is not None else None})
            print(json.dumps(samples[-1]), flush=True)
            next_s += every_s
    tracker.finish()
    last, half = samples[-1], min(samples, key=lambda s: abs(s["t_s"] - samples[-1]["t_s"] / 2))
    minutes = (last["t_s"] - half["t_s"]) / 60
    return {"scene_seed": scene, "difficulty": "medium", "duration_s": duration, "width": width, "height": height,
            "frames_ok": ok, "rss_before_tracking_mb": round(base, 1),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "rss_growth_second_half_mb_per_min": round((last["rss_mb"] - half["rss_mb"]) / max(minutes, 1e-9), 2),
            "map_growth_second_half_mb_per_min": round((last["map_arrays_mb"] - half["map_arrays_mb"])
                                                       / max(minutes, 1e-9), 3),
            "map_keyframes_second_half_per_min": round((last["map_keyframes"] - half["map_keyframes"])
                                                       / max(minutes, 1e-9), 1),
            "rss_growth_per_map_keyframe_kb": round(1024 * (last["rss_mb"] - half["rss_mb"])
                                                    / max(last["map_keyframes"] - half["map_keyframes"], 1), 1),
            "samples": samples}


def _arrays(kf):
    o = kf.observations
    return [a for a in (kf.image, kf.gt_depth, kf.world_T_cam, o.uv, o.depth, o.reproj_error, o.landmark_ids)
            if isinstance(a, np.ndarray)]


def report_meta(command: str) -> dict:
    """Command, date, commit and machine of a report (both reports of this script)."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=ROOT).stdout.strip()
    return {"command": command, "date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "commit": commit,
            "machine": f"{os.cpu_count()} CPUs, {platform.platform()}, Python {platform.python_version()}",
            "load_average_end": os.getloadavg()[0]}


def write_memory(result: dict, command: str, stem: str) -> None:
    out_dir = ROOT / "benchmarks" / "results"
    meta = report_meta(command)
    commit = meta["commit"]
    (out_dir / f"{stem}.json").write_text(json.dumps({"meta": meta, **result}, indent=1) + "\n")
    r = result
    lines = ["# VIO memory over a long sequence", "",
             f"Command: `{command}`; {meta['date']}, commit {commit}; {meta['machine']}.", "",
             f"`tracker=gtsam_vio` alone on a {r['duration_s']:g} s medium sequence (held-out scene {r['scene_seed']}, "
             f"{r['width']}x{r['height']} gray, IMU noise on), streamed; the map keeps every keyframe and releases "
             "images older than the penalty selector's history, as the pipeline does. "
             f"{r['frames_ok']} frames ok.", "",
             f"- resident memory before tracking {r['rss_before_tracking_mb']} MB, process peak {r['peak_rss_mb']} MB "
             "(rendering the sequence included)",
             f"- growth over the second half: process {r['rss_growth_second_half_mb_per_min']} MB/min, "
             f"arrays held by the map {r['map_growth_second_half_mb_per_min']} MB/min "
             "(per keyframe: pose and observations, by design)",
             f"- the map gained {r['map_keyframes_second_half_per_min']} keyframes/min: "
             f"{r['rss_growth_per_map_keyframe_kb']} KB of process growth per map keyframe (its pose, "
             "observations, covisibility weights and landmark index: the map is the output and grows with the "
             "keyframes); the tracker's window (factor slots, landmarks) stays bounded, see the table", "",
             "| t (s) | RSS (MB) | map keyframes | images held | map arrays (MB) | factor slots | window landmarks |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {s['t_s']} | {s['rss_mb']} | {s['map_keyframes']} | {s['map_images_held']} | {s['map_arrays_mb']} "
              f"| {s.get('factor_slots')} | {s.get('window_landmarks')} |" for s in r["samples"]]
    (out_dir / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out_dir / stem}.json/.md")


def sparse_point_stats(kmap, gt_depths: dict) -> dict:
    """Per map keyframe: points passing the paper's filter and their depth error against the
    rendered depth of its frame (``gt_depths``: frame index -> HxW; a tracker's keyframes carry
    no ground truth)."""
    counts, errs = [], []
    for kid in kmap.ids():
        kf = kmap.get(kid)
        o = kf.observations
        keep = (o.depth > 0) & (o.depth <= 5.0) & (o.reproj_error <= 2.0)
        counts.append(int(keep.sum()))
        gt_depth = kf.gt_depth if kf.gt_depth is not None else gt_depths.get(kf.frame_index)
        if gt_depth is not None and keep.any():
            u = np.clip(np.round(o.uv[keep, 0]).astype(int), 0, gt_depth.shape[1] - 1)
            v = np.clip(np.round(o.uv[keep, 1]).astype(int), 0, gt_depth.shape[0] - 1)
            g = gt_depth[v, u]
            valid = g > 0
            errs.extend(np.abs(o.depth[keep][valid] - g[valid]).tolist())
    if not counts:
        return {}
    errs = np.asarray(errs)
    return {"points_per_kf": round(float(np.mean(counts)), 1),
            "depth_err_median_m": round(float(np.median(errs)), 4) if errs.size else None,
            "depth_err_p90_m": round(float(np.percentile(errs, 90)), 4) if errs.size else None}


VARIANTS = {"plain": (False, ""), "blur+distortion": (True, DISTORTION)}


DIFFICULTIES = ("easy", "medium", "difficult")


def sequences(quick: bool, variants: list[str] | None = None, scenes: list[int] | None = None,
              difficulties: list[str] | None = None):
    """``(difficulty, scene seed, trajectory seed, variant, blur, distortion)`` of each run;
    ``scenes``: scene seeds of ``HELD_OUT`` (default all; quick: the first); ``difficulties``
    a subset of ``DIFFICULTIES`` (default all)."""
    seeds = HELD_OUT[:1] if quick else [s for s in HELD_OUT if scenes is None or s[0] in scenes]
    variants = variants or (["plain"] if quick else list(VARIANTS))
    for difficulty in difficulties or DIFFICULTIES:
        for scene, traj in seeds:
            for label in variants:
                yield (difficulty, scene, traj, label) + VARIANTS[label]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--duration", type=float, default=None, help="seconds per sequence (default 60, quick 20)")
    ap.add_argument("--trackers", default=DEFAULT_TRACKERS)
    ap.add_argument("--scenes", default=None,
                    help=f"comma-separated held-out scene seeds (default: all of {', '.join(str(s) for s, _ in HELD_OUT)})")
    ap.add_argument("--append", action="store_true",
                    help="add to the committed table (runs of the same sequence and tracker are replaced)")
    ap.add_argument("--variants", default=None,
                    help=f"comma-separated subset of {','.join(VARIANTS)} (default: all; quick: plain)")
    ap.add_argument("--difficulties", default=None,
                    help=f"comma-separated subset of {','.join(DIFFICULTIES)} (default: all)")
    ap.add_argument("--memory", action="store_true",
                    help="gtsam_vio's memory over one long sequence (default 600 s at 376x240) instead of the table")
    args = ap.parse_args()
    if args.memory:
        duration = args.duration or (30.0 if args.quick else 600.0)
        write_memory(memory_run(duration, 376, 240, 5.0 if args.quick else 30.0),
                     "python benchmarks/vio.py --memory" + (" --quick" if args.quick else "")
                     + (f" --duration {args.duration:g}" if args.duration else ""),
                     "vio_memory_quick" if args.quick else "vio_memory")
        return
    duration = args.duration or (20.0 if args.quick else 60.0)
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset

    rows, kept = [], []
    stem = "vio_quick" if args.quick else "vio"
    if args.append and (ROOT / "benchmarks" / "results" / f"{stem}.json").is_file():
        old = json.loads((ROOT / "benchmarks" / "results" / f"{stem}.json").read_text())
        kept = old["runs"]
    variants = args.variants.split(",") if args.variants else None
    scenes = [int(s) for s in args.scenes.split(",")] if args.scenes else None
    if scenes and not set(scenes) <= {s for s, _ in HELD_OUT}:
        ap.error(f"--scenes: held-out scene seeds are {', '.join(str(s) for s, _ in HELD_OUT)}")
    unknown = set(variants or ()) - set(VARIANTS)
    if unknown:
        ap.error(f"--variants: unknown {', '.join(sorted(unknown))}; choose from {', '.join(VARIANTS)}")
    difficulties = args.difficulties.split(",") if args.difficulties else None
    unknown = set(difficulties or ()) - set(DIFFICULTIES)
    if unknown:
        ap.error(f"--difficulties: unknown {', '.join(sorted(unknown))}; choose from {', '.join(DIFFICULTIES)}")
    started = report_meta(command_line(args))
    made_by = f"{started['command']} ({started['date']}, commit {started['commit']})"   # each row says its run
    runs, trackers = list(sequences(args.quick, variants, scenes, difficulties)), args.trackers.split(",")
    shown = progress(len(runs) * len(trackers), "vio")
    for difficulty, scene, traj, label, blur, dist in runs:
        t0 = time.perf_counter()
        ds = SyntheticDataset(SyntheticConfig(scene_seed=scene, trajectory_seed=traj, difficulty=difficulty,
                                              duration_s=duration, width=752, height=480, gray=True,
                                              imu_noise=True, motion_blur=blur, distortion=dist))
        frames = list(ds)
        gt = ds.groundtruth_trajectory()
        print(f"{difficulty} s{scene} {label}: {len(frames)} frames ready in {time.perf_counter() - t0:.0f} s",
              flush=True)
        for name in trackers:
            r = run_tracker(name, frames, ds.rig, gt)
            r.update({"difficulty": difficulty, "scene_seed": scene, "trajectory_seed": traj, "variant": label,
                      "made_by": made_by})
            rows.append(r)
            print(json.dumps(r), flush=True)
            write(merged(kept, rows), args, duration)   # partial tables survive an interrupted benchmark
            shown.update()
        del frames
    shown.close()
    write(merged(kept, rows), args, duration)


def merged(kept: list[dict], new: list[dict]) -> list[dict]:
    """``kept`` runs not redone by ``new`` (same difficulty, scene, variant, tracker), then ``new``."""
    def key(r):
        return r["difficulty"], r["scene_seed"], r["variant"], r["tracker"]
    redone = {key(r) for r in new}
    return [r for r in kept if key(r) not in redone] + new


def command_line(args) -> str:
    """The command that reproduces this run of the table."""
    return ("python benchmarks/vio.py" + (" --quick" if args.quick else "")
            + (f" --trackers {args.trackers}" if args.trackers != DEFAULT_TRACKERS else "")
            + (f" --variants {args.variants}" if args.variants else "")
            + (f" --scenes {args.scenes}" if args.scenes else "")
            + (f" --difficulties {args.difficulties}" if args.difficulties else "")
            + (f" --duration {args.duration:g}" if args.duration is not None else "") + (" --append" if args.append else ""))


def write(rows, args, duration) -> None:
    out_dir = ROOT / "benchmarks" / "results"
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = "vio_quick" if args.quick else "vio"
    meta = report_meta(command_line(args))
    commit = meta["commit"]
    meta |= {"duration_s": duration, "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    runs = Counter(r.get("made_by", "unrecorded") for r in rows)
    (out_dir / f"{stem}.json").write_text(json.dumps({"meta": meta, "runs": rows}, indent=1) + "\n")
    cols = ["difficulty", "scene_seed", "variant", "tracker", "ate_rmse_m", "align", "scale_error",
            "initialised_at_frame", "longest_not_ok_s", "frontend_ms", "backend_ms_per_kf", "init_ms_per_attempt",
            "points_per_kf",
            "depth_err_median_m", "depth_err_p90_m"]
    lines = [f"# VIO benchmark{' (quick)' if args.quick else ''}", "",
             f"Command: `{meta['command']}`; {meta['date']}, commit {commit}; {meta['machine']}; "
             f"1-minute load average at the end {meta['load_average_end']:.1f} (the machine is shared: timings "
             f"are upper bounds). {duration:g} s sequences, 752x480 gray, IMU noise on, held-out seeds.", "",
             "Rows come from (each row's `made_by` in the JSON):", "",
             *[f"- `{run}`: {n} rows" for run, n in runs.items()], "",
             "Targets (issue 6): ATE <= 3 cm easy/medium, <= 6 cm difficult, scale error < 1 %, no loss > 1 s, "
             "frontend <= 16 ms/frame, backend <= 78 ms/keyframe (while tracking; a start's window solves are "
             "`init_ms_per_attempt`).", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join("" if r.get(c) is None else str(r.get(c)) for c in cols) + " |")
    lines += ["", "Per difficulty (mean over scenes; ATE also the worst):", "",
              "| difficulty | variant | tracker | runs | ate_mean_m | ate_max_m | scale_error_mean | "
              "longest_not_ok_max_s | frontend_ms | backend_ms_per_kf |", "|" + "---|" * 10]
    for key in dict.fromkeys((r["difficulty"], r["variant"], r["tracker"]) for r in rows):
        group = [r for r in rows if (r["difficulty"], r["variant"], r["tracker"]) == key]

        def mean(c, g=group):
            vals = [r[c] for r in g if r.get(c) is not None and np.isfinite(r[c])]
            return round(float(np.mean(vals)), 4) if vals else ""

        ates = [r["ate_rmse_m"] for r in group if r.get("ate_rmse_m") is not None]
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {len(group)} | {mean('ate_rmse_m')} | "
                     f"{max(ates) if ates else ''} | {mean('scale_error')} | "
                     f"{max(r.get('longest_not_ok_s') or 0 for r in group)} | {mean('frontend_ms')} | "
                     f"{mean('backend_ms_per_kf')} |")
    (out_dir / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out_dir / stem}.json/.md")


if __name__ == "__main__":
    sys.exit(main())
