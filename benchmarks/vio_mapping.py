"""What options of the VIO system (end-of-run steps, tracker settings) do to its trajectory and its mesh, on the tracker's tuning sequences.

    python benchmarks/vio_mapping.py                                      # every row, tuning sequences
    python benchmarks/vio_mapping.py --rows base,refuse --sequences 0e   # the default sequence (reported, not tuned on)
    python benchmarks/vio_mapping.py --summarise results/vio_mapping.json --note TEXT

Each run is the shipped default, ``python -m smapkit progress.enabled=false`` (``gtsam_vio``),
on the synthetic sequence ``dataset.scene_seed=S dataset.trajectory_seed=S
dataset.difficulty=D`` (a sequence ``1m`` is seed 1, medium) with a row's overrides. The
tuning sequences are 1e, 1m, 2e, 2m (the tracker's, as in its config docstrings); 0e is the
default sequence, which the README reports. Rows run in turn per sequence. The report gives per
run the trajectory ATE, the fused map's scale error (``metrics.json``'s ``map_poses``), mesh
precision / recall / F, mapped keyframes, real-time factor, frame-to-map latency p95 and, with
``pipeline.refuse_moved``, the range of depth scales applied; per row the means over the
sequences (of the scale error's size). Run folders with a ``metrics.json`` in ``--work`` are read, not run again.

Writes ``NAME.json`` and ``NAME.md`` (``--name``, default ``vio_mapping``) into ``--out``
(default ``benchmarks/results``).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_common import (RESULTS, add_report_options, every_pixel_fused, markdown_table, report_markdown,
                          report_meta, rewrite_report, track, write_results)

# a start that needs neither 4 s nor much parallax (slow handheld motion): a 1.5 s / 6 keyframe window at half
# the parallax, started at once when the scale is flat, refinements held to 7 s of history and free to change
# the scale x2
EARLY_START = ["tracker.init_min_span_s=1.5", "tracker.init_keyframes=6", "tracker.init_ref_parallax_deg=1.5",
               "tracker.init_kf_parallax_deg=1.0", "tracker.init_max_wait_s=0.0",
               "tracker.refine_max_scale_change=2.0", "tracker.refine_min_history_s=7.0"]
FULL_SEARCH = ["tracker.init_absolute_if_unbracketed=false", "tracker.init_scale_tolerance=0.001"]
START_2S = ["tracker.init_min_span_s=2.0", "tracker.init_keyframes=10"]   # a 2 s start window
# no depth for a keyframe whose view 3 of the last depth keyframes already see
COVERED = ["keyframes.skip_covered=0.8", "keyframes.coverage_min_views=3"]
# the tracker's cheaper settings: fewer tracks, looser batch solves
FAST_TRACKER = ["tracker.frontend.max_features=120", "tracker.backend.lm_tolerance=0.0001",
                "tracker.refine_tolerance=0.0001"]
ROWS = {   # name -> overrides of the shipped default
    "base": [],
    "refine3": ["tracker.refine_after_s=[3.0,6.0,9.0,20.0,40.0]"],
    "refuse": ["pipeline.refuse_moved=true"],
    "refuse_unscaled": ["pipeline.refuse_moved=true", "pipeline.refuse_scale_depth=false"],
    "final": ["pipeline.final_trajectory=true"],
    "final_refuse": ["pipeline.final_trajectory=true", "pipeline.refuse_moved=true"],
    "early_refuse": ["tracker.refine_defer_map=false", "pipeline.refuse_moved=true"],
    "spa": ["+mvs=spa"],                                     # the user's command: the network's depth alone
    "spa_refuse": ["+mvs=spa", "pipeline.refuse_moved=true"],
    "spa_filtered": ["+mvs=spa", "fuser=open3d_filtered"],    # depth-edge pixels dropped, two observations a voxel
    # tracker settings that cost less CPU or start sooner (benchmarks/results/vio_mapping_tracker.md)
    "tri": ["tracker.triangulate_after_solve=false"],        # one window solve a keyframe
    "it10": ["tracker.init_solve_iterations=10"],            # shorter solves in the start's scale search
    "tri_it10": ["tracker.triangulate_after_solve=false", "tracker.init_solve_iterations=10"],
    "start2s": START_2S,
    "refine1": ["tracker.refine_after_s=[3.0]"],             # one history refinement, not two
    # the 2 s start, its first refinement (and so the map) held until 7 s of history, as the 4 s start's
    "start2s_h7": [*START_2S, "tracker.refine_min_history_s=7.0"],
    "early": EARLY_START,
    "early_refused": [*EARLY_START, "pipeline.refuse_moved=true"],   # early, fused again at the final poses
    # no depth for a keyframe whose view earlier depth keyframes already see (benchmarks/results/vio_mapping_covered.md)
    "covered": COVERED,
    "covered90": ["keyframes.skip_covered=0.9", "keyframes.coverage_min_views=3"],
    "covered_2v": ["keyframes.skip_covered=0.8", "keyframes.coverage_min_views=2"],
    # a cheaper sliding window: no extra iSAM2 iteration a keyframe; fewer tracker keyframes (parallax 1.5 / 2 deg)
    "ex0": ["tracker.backend.extra_iterations=0"],
    "kf15": ["tracker.kf_parallax_deg=1.5"],
    "kf2": ["tracker.kf_parallax_deg=2.0"],
    "ex0_kf2": ["tracker.backend.extra_iterations=0", "tracker.kf_parallax_deg=2.0"],
    # fewer tracks (frontend and window; the tracker alone: 20 % / 31 % less CPU at 120 / 100)
    "f120": ["tracker.frontend.max_features=120"],
    "f100": ["tracker.frontend.max_features=100"],
    "f120_kf15": ["tracker.frontend.max_features=120", "tracker.kf_parallax_deg=1.5"],
    # a cheaper photometric check of the network's depth: fewer of the window's sources (default 7)
    "check5": ["mvs.sweep.max_sources=5"],
    "check4": ["mvs.sweep.max_sources=4"],
    # the map held to the last history refinement; the start window's keyframes mapped at the
    # second refinement (vio_mapping_start_at2.md)
    "to_last": ["tracker.refine_defer_map_to_last=true"],
    "map_start": ["tracker.refine_map_start=true"],
    "to_last_start": ["tracker.refine_defer_map_to_last=true", "tracker.refine_map_start=true"],
    # shorter queues between the stages: tracking waits sooner, a keyframe waits behind fewer
    "queue1": ["pipeline.queue_size=1"],
    "queue2": ["pipeline.queue_size=2"],
    # the defaults before benchmarks/results/vio_mapping_start.md: the start's scale search from every
    # hypothesis with a 0.1 % stop; the keyframes before the first refinement deferred (no early depth)
    "full_search": FULL_SEARCH,
    "deferred_depth": ["tracker.refine_early_depth=false"],
    "full_search_deferred": [*FULL_SEARCH, "tracker.refine_early_depth=false"],
    # no up-to-scale poses before the visual-inertial start (the default before the visual start)
    "no_visual_start": ["tracker.visual_start=false"],
    "mapkd08": ["tracker.map_keyframe_distance=0.08"],      # denser map keyframes (the choice is among tracker keyframes)
    # the TSDF's truncation distance (default 0.08 m; 0.15 m, the paper's, before: benchmarks/results/vio_mapping_trunc.md)
    "trunc06": ["fuser.sdf_trunc=0.06"],
    "trunc10": ["fuser.sdf_trunc=0.1"],
    "trunc15": ["fuser.sdf_trunc=0.15"],
    "spa_trunc06": ["+mvs=spa", "fuser.sdf_trunc=0.06"],
    "spa_trunc15": ["+mvs=spa", "fuser.sdf_trunc=0.15"],
    # the user's +mvs=spa (issue 25: mesh F 0.6): fusion limited to 3 m, denser map keyframes, the fine stage
    "spa_dmax3": ["+mvs=spa", "fuser.depth_max=3.0"],
    "spa_mapkd07": ["+mvs=spa", "tracker.map_keyframe_distance=0.07"],
    "spa_fine": ["+mvs=spa_fine"],
    # every pixel fused (issue 24, lever 5), measured at the truncation 0.06: the fine stage's depth fills the
    # check's holes at confidence 0.03, weighted by torch_tsdf; the same with the coarse network's depth; open3d
    # (no weights) fusing the coarse network's depth at full weight
    "fill": ["fuser.sdf_trunc=0.06", "mvs.weights=spa_fine_full.pt", *every_pixel_fused(0.03)],
    "fill_coarse": ["fuser.sdf_trunc=0.06", *every_pixel_fused(0.1)],
    "fill_o3d": ["fuser.sdf_trunc=0.06", "mvs.refine_keep=true"],
    # the check's small holes filled: unconfirmed pixels within N px (at 256x192) of a confirmed one keep the network's depth
    "fill_r4": ["mvs.refine_fill_px=4"],
    "fill_r8": ["mvs.refine_fill_px=8"],
    "fill_r16": ["mvs.refine_fill_px=16"],
    # ... filled from the confirmed depth around them where it agrees with the network's within 5 %
    "fill_i8": ["mvs.refine_fill_px=8", "mvs.refine_fill_from=confirmed"],
    "fill_i16": ["mvs.refine_fill_px=16", "mvs.refine_fill_from=confirmed"],
    # ... only where enough of the neighbourhood is confirmed / the confirmed depth there is one surface
    "fill_share03": ["mvs.refine_fill_min_share=0.3"],
    "fill_share05": ["mvs.refine_fill_min_share=0.5"],
    "fill_spread05": ["mvs.refine_fill_max_spread=0.05"],
    "fill_spread10": ["mvs.refine_fill_max_spread=0.1"],
    # the tracker's batch solves stop sooner (Levenberg-Marquardt error tolerance, default 1e-6)
    "lmtol4": ["tracker.backend.lm_tolerance=0.0001"],          # the start's scale search and first window
    "rtol4": ["tracker.refine_tolerance=0.0001"],               # the history refinements
    "rejnext": ["tracker.backend.reject_in_next_update=true"],   # outliers leave with the next keyframe's update
    "tol4": ["tracker.backend.lm_tolerance=0.0001", "tracker.refine_tolerance=0.0001"],
    # the cheaper settings measured one at a time, together: the tracker's and the depth stage's (vio_mapping_fast.md)
    "fast_tracker": FAST_TRACKER,
    "fast": [*FAST_TRACKER, *COVERED],
    # fewer sources for the network and its check, alone and with no depth for covered keyframes
    "src5": ["mvs.max_sources=5"],
    "covered_src5": ["mvs.max_sources=5", *COVERED],
}
DIFFICULTY = {"e": "easy", "m": "medium", "d": "difficult"}
KEYS = ("ate_cm", "map_scale_abs_pct", "precision", "recall", "fscore", "mapped_keyframes", "realtime_factor",
        "latency_p95_s")


def sequence_overrides(name: str) -> list[str]:
    """``"1m"`` -> the dataset overrides of seed 1, medium."""
    seed, difficulty = name[:-1], DIFFICULTY.get(name[-1:])
    if not seed.isdigit() or difficulty is None:
        raise SystemExit(f"sequence {name!r}: a seed and e / m / d, e.g. 1m")
    return [f"dataset.scene_seed={seed}", f"dataset.trajectory_seed={seed}", f"dataset.difficulty={difficulty}"]


def scores(metrics: dict) -> dict:
    """The report's numbers of one run's ``metrics.json``."""
    mesh, refusion = metrics.get("mesh") or {}, metrics.get("refusion") or {}
    map_scale = (metrics.get("map_poses") or {}).get("sim3_scale")
    # how much larger the fused map is than the truth (the Sim3 fit's scale maps it onto the truth)
    map_pct = round(100 * (1 / map_scale - 1), 2) if map_scale else None
    return {"ate_cm": round(100 * metrics["trajectory"]["ate_rmse_m"], 2),
            "map_scale_pct": map_pct, "map_scale_abs_pct": None if map_pct is None else abs(map_pct),
            **{k: round(mesh[k], 4) for k in ("precision", "recall", "fscore") if k in mesh},
            "mapped_keyframes": metrics["mapped_keyframes"],
            "realtime_factor": metrics["timing_ms"].get("realtime_factor"),
            "latency_p95_s": (metrics.get("latency") or {}).get("p95_s"),
            "depth_scales": [refusion["scale_min"], refusion["scale_max"]] if "scale_min" in refusion else None}


def row_means(runs: dict[str, dict]) -> dict:
    """Means of ``KEYS`` over a row's runs (per sequence)."""
    return {k: round(sum(r[k] for r in runs.values()) / len(runs), 4) for k in KEYS
            if runs and all(r.get(k) is not None for r in runs.values())}


def run_sequence(overrides: list[str], run_dir: Path, timeout_s: float) -> dict:
    if not (run_dir / "metrics.json").is_file():
        cmd = [sys.executable, "-m", "smapkit", "progress.enabled=false", *overrides, f"hydra.run.dir={run_dir}"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return scores(json.loads((run_dir / "metrics.json").read_text()))


def markdown(meta: dict, runs: dict, note: str) -> str:
    rows = []
    for name, per_seq in runs.items():
        for seq, r in per_seq.items():
            rows.append([name, seq, r["ate_cm"], r.get("map_scale_pct", ""), r.get("precision"), r.get("recall"),
                         r.get("fscore"), r["mapped_keyframes"], r["realtime_factor"], r.get("latency_p95_s", ""),
                         r["depth_scales"] or ""])
        mean = row_means(per_seq)
        rows.append([f"**{name}**", "mean", mean.get("ate_cm"), mean.get("map_scale_abs_pct", ""),
                     mean.get("precision"), mean.get("recall"), mean.get("fscore"), "", mean.get("realtime_factor"),
                     mean.get("latency_p95_s", ""), ""])
    table = markdown_table(["row", "sequence", "ATE cm", "map scale error % (mean: of |error|)", "mesh P", "mesh R",
                            "mesh F", "mapped keyframes", "real-time factor", "latency p95 s", "depth scales"], rows)
    how = ("Each run: `python -m smapkit progress.enabled=false dataset.scene_seed=S dataset.trajectory_seed=S "
           "dataset.difficulty=D OVERRIDES` (the shipped default, gtsam_vio). Rows: " +
           "; ".join(f"{n}: {' '.join(o) or '(default)'}" for n, o in ROWS.items() if n in runs) + ".")
    return report_markdown("Options of the VIO system", meta, how, table, note)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--sequences", default="1e,1m,2e,2m", help="seed + e / m / d (tuning: 1e,1m,2e,2m)")
    ap.add_argument("--work", type=Path, default=None, help="run folders (default: a temporary folder)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per run")
    ap.add_argument("--name", default="vio_mapping")
    add_report_options(ap, "vio_mapping")
    args = ap.parse_args()
    if args.summarise:
        rewrite_report(args.summarise, args.out, args.name, args.note,
                       lambda saved: markdown(saved, saved["runs"], saved["note"]))
        return
    names = [n for n in args.rows.split(",") if n]
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        raise SystemExit(f"unknown rows {unknown}; rows: {', '.join(ROWS)}")
    sequences = [s for s in args.sequences.split(",") if s]
    data = {s: sequence_overrides(s) for s in sequences}
    meta = report_meta(args.note)
    work = args.work or Path(tempfile.mkdtemp(prefix="smapkit_vio_mapping_"))
    runs: dict[str, dict[str, dict]] = {n: {} for n in names}
    for seq, name in track([(s, n) for s in sequences for n in names], "vio_mapping"):
        runs[name][seq] = run_sequence(data[seq] + ROWS[name], work / name / seq, args.timeout_s)
    write_results(args.out, args.name, {**meta, "rows": {n: ROWS[n] for n in names}, "runs": runs,
                                        "means": {n: row_means(r) for n, r in runs.items()}},
                  markdown(meta, runs, args.note))
    print(f"wrote {args.out / (args.name + '.md')}")


if __name__ == "__main__":
    main()
