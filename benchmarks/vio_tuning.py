"""``tracker=gtsam_vio`` alone on the tuning sequences, one row per setting: where its defaults are chosen.

    python benchmarks/vio_tuning.py --rows default,refine_36 --sequences 1e,2e,3e,4e --variants blur+distortion

The sequences of ``benchmarks/vio.py`` (smapkit's world at 752x480 gray, IMU noise on, 60 s),
but on the tuning seeds (``1e`` = scene and trajectory seed 1, easy), never the held-out
101-103 that ``vio.py`` reports. Each row is a set of ``tracker.*`` overrides; per run: ATE
RMSE after SE3 alignment over the frames reported ``ok`` (recovered poses included), the scale
error (Sim3), the frame of initialisation and the CPU seconds of the run (tracking and
scoring). The rows run in turn on each sequence (one rendering). Writes
``benchmarks/results/<--name>.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from bench_common import RESULTS, add_report_options, markdown_table, report_markdown, report_meta, rewrite_report, \
    write_results
from vio import DIFFICULTIES, VARIANTS, run_tracker

ROWS = {
    "default": [],
    "refine_36": ["refine_after_s=[3.0,6.0]", "recover_max_frames=200"],   # the default until the fourteenth session
    # refine_2040_reach (refine_after_s=[3.0,6.0,20.0,40.0] recover_max_frames=500, re-posing all they move) is
    # the default since the fourteenth session (results/vio_tuning.md)
    "klt15": ["frontend.klt_window=15"],
    "refill70": ["frontend.refill_ratio=0.7"],                             # fewer detections
    "vs_ray12": ["visual_start_min_ray_angle_deg=1.2"],                   # the visual start before the 22nd session
    # the batch solves stop sooner (Levenberg-Marquardt error tolerance, default 1e-6)
    "lmtol4": ["backend.lm_tolerance=0.0001"],                             # the start's scale search, first window
    "rtol4": ["refine_tolerance=0.0001"],                                  # the history refinements
    "rejnext": ["backend.reject_in_next_update=True"],                    # outliers leave with the next keyframe's update
}
"""Row name -> ``GtsamVioConfig`` overrides (dotlist, without the ``tracker.`` prefix)."""
COLUMNS = ["ate_rmse_m", "scale_error", "initialised_at_frame", "longest_not_ok_s", "frontend_ms", "backend_ms_per_kf", "cpu_s"]


def tracker_config(overrides: list[str]):
    """``GtsamVioConfig`` with ``overrides`` applied (an unknown key is an error naming it)."""
    from omegaconf import OmegaConf

    from smapkit_plugins.trackers.gtsam_vio.config import GtsamVioConfig

    merged = OmegaConf.merge(OmegaConf.structured(GtsamVioConfig()), OmegaConf.from_dotlist(overrides))
    return OmegaConf.to_object(merged)


def parse_sequence(text: str) -> tuple[int, str]:
    """``"3m"`` -> ``(3, "medium")``."""
    by_letter = {d[0]: d for d in DIFFICULTIES}
    if len(text) < 2 or not text[:-1].isdigit() or text[-1] not in by_letter:
        raise ValueError(f"sequence {text!r}: a seed and e / m / d, as 1e or 4m")
    seed = int(text[:-1])
    if 101 <= seed <= 103:
        raise ValueError(f"sequence {text!r}: seeds 101-103 are vio.py's held-out sequences, never tuned on")
    return seed, by_letter[text[-1]]


def render(result: dict) -> str:
    rows = [[r["sequence"], r["variant"], r["row"], *[r.get(c) for c in COLUMNS]] for r in result["runs"]]
    means = []
    for name in result["rows"]:
        for variant in result["variants"]:
            runs = [r for r in result["runs"] if r["row"] == name and r["variant"] == variant]
            if runs:   # a run with too few frames ok has no ATE: the mean is of the others, the count says so
                values = [[r[c] for r in runs if r.get(c) is not None] for c in ("ate_rmse_m", "scale_error", "cpu_s")]
                means.append([name, variant, len(values[0]), *[float(np.mean(v)) if v else None for v in values]])
    how = (f"{result['duration_s']:g} s sequences, 752x480 gray, IMU noise on, tuning seeds; tracker alone, one "
           "process, the rows in turn per sequence; CPU seconds of each run, tracking and scoring.")
    table = ["| row | overrides |", "|---|---|", *[f"| {n} | `{' '.join(result['overrides'][n]) or '(defaults)'}` |"
                                                 for n in result["rows"]], "",
             *markdown_table(["sequence", "variant", "row", *COLUMNS], rows), "", "Means per row:", "",
             *markdown_table(["row", "variant", "runs with ATE", "ate_mean_m", "scale_error_mean", "cpu_s_mean"], means)]
    return report_markdown("gtsam_vio on the tuning sequences", result, how, table, result.get("note", ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="default,refine_36", help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--sequences", default="1e,2e,3e,4e", help="comma-separated tuning sequences (seed + e/m/d)")
    ap.add_argument("--variants", default="blur+distortion", help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per sequence")
    ap.add_argument("--name", default="vio_tuning", help="report name under benchmarks/results")
    add_report_options(ap, "vio_tuning")
    args = ap.parse_args()
    if args.summarise:
        rewrite_report(args.summarise, RESULTS, args.name, args.note, render)
        return
    rows, variants = args.rows.split(","), args.variants.split(",")
    unknown = [r for r in rows if r not in ROWS] + [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown rows or variants: {', '.join(unknown)}")
    try:
        sequences = [(s, *parse_sequence(s)) for s in args.sequences.split(",")]
    except ValueError as exc:
        ap.error(str(exc))
    configs = {r: tracker_config(ROWS[r]) for r in rows}
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset

    result = report_meta(args.note) | {"duration_s": args.duration, "rows": rows, "variants": variants,
                                       "overrides": {r: ROWS[r] for r in rows}, "note": args.note, "runs": []}
    for label, seed, difficulty in sequences:
        for variant in variants:
            blur, distortion = VARIANTS[variant]
            ds = SyntheticDataset(SyntheticConfig(scene_seed=seed, trajectory_seed=seed, difficulty=difficulty,
                                                  duration_s=args.duration, width=752, height=480, gray=True,
                                                  imu_noise=True, motion_blur=blur, distortion=distortion))
            frames, gt = list(ds), ds.groundtruth_trajectory()
            for row in rows:
                t0 = time.process_time()
                r = run_tracker("gtsam_vio", frames, ds.rig, gt, config=configs[row])
                run = {"sequence": label, "variant": variant, "row": row, "cpu_s": round(time.process_time() - t0, 1),
                       **{c: r.get(c) for c in COLUMNS if c != "cpu_s"}}
                result["runs"].append(run)
                print(run, flush=True)
                write_results(RESULTS, args.name, result, render(result))   # partial tables survive
            del frames


if __name__ == "__main__":
    main()
