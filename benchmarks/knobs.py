"""What the speed knobs of the default run (ground-truth poses) cost in mesh quality: keyframe rate and the check.

    python benchmarks/knobs.py                                   # every row on the validation seeds
    python benchmarks/knobs.py --rows paper,planes12 --seeds 0 --name knobs_room0   # the default room
    python benchmarks/knobs.py --summarise results/knobs.json --note TEXT

Each run is ``python -m smapkit tracker=groundtruth`` (the default system with ground-truth
poses, whose ``tracker.keyframe_distance`` the ``kd*`` rows set; ``threads.BASE``) on a synthetic
room ``dataset.scene_seed=S dataset.trajectory_seed=S`` with a row's overrides, run as a user
runs it (``benchmarks/threads.py``'s ``run_once``). Rows are taken in turn per seed, so the
machine's load reaches each alike; the report gives per row and seed the keyframes made, mesh
F-score, accuracy and completeness, keyframe AbsRel, real-time factor, MVS milliseconds per
keyframe and frame-to-map latency p95, and per row the mean F and real-time factor over the
seeds. Choose a default on the validation seeds (500, 501: the default), report it elsewhere.

Writes ``NAME.json`` and ``NAME.md`` (``--name``, default ``knobs``) into ``--out`` (default
``benchmarks/results``).
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from bench_common import (CONFIDENCE_WEIGHTED, RESULTS, add_report_options, every_pixel_fused, markdown_table,
                          report_markdown, report_meta, rewrite_report, track, write_results)
from threads import BASE, run_once

FINE = "mvs.weights=spa_fine_full.pt"


ROWS = {   # name -> overrides of the default run with ground-truth poses (BASE)
    "paper": [],                                            # the paper's keyframe rule (0.1) and check
    "kd015": ["tracker.keyframe_distance=0.15"],
    "kd020": ["tracker.keyframe_distance=0.2"],
    "kd025": ["tracker.keyframe_distance=0.25"],
    "planes12": ["mvs.sweep.num_planes=12"],                # the check with half its planes
    "check4": ["mvs.sweep.max_sources=4"],                  # the check on 4 of the 7 sources
    "planes8": ["mvs.sweep.num_planes=8"],
    "planes12_check4": ["mvs.sweep.num_planes=12", "mvs.sweep.max_sources=4"],
    "planes8_fine5": ["mvs.sweep.num_planes=8", "mvs.sweep.refine_planes=5"],   # coarse to fine: 13 planes
    "planes13": ["mvs.sweep.num_planes=13"],                # the cost of planes8_fine5 in uniform planes
    "torch_tsdf": ["fuser=torch_tsdf"],                     # the peer of the rows below
    "torch_conf": [*CONFIDENCE_WEIGHTED],
    # every pixel fused: the network's unconfirmed depth at a low confidence fills the holes
    "fill10": every_pixel_fused(0.1),
    "fill03": every_pixel_fused(0.03),
    # the check on the network with the full-size fine stage (issue 24, lever 1; weights/README.md)
    "fine": [FINE],
    # both: the fine stage's depth fills the check's holes (issue 24, lever 5), at the paper's truncation
    "fine_fill10": ["fuser.sdf_trunc=0.15", FINE, *every_pixel_fused(0.1)],
    "fine_fill03": ["fuser.sdf_trunc=0.15", FINE, *every_pixel_fused(0.03)],
    "fine_fill01": ["fuser.sdf_trunc=0.15", FINE, *every_pixel_fused(0.01)],
    # the TSDF's truncation distance (0.08 since knobs_trunc.md / vio_mapping_trunc.md; 0.15, the paper's,
    # before: rows measured before 2026-12-24 ran with it) and weight cap (64)
    **{f"trunc{round(100 * t):02d}": [f"fuser.sdf_trunc={t}"] for t in (0.15, 0.04, 0.05, 0.06, 0.08, 0.1, 0.2)},
    "weight16": ["fuser.sdf_trunc=0.15", "fuser.max_weight=16.0"],
    "trunc06_torch": ["fuser.sdf_trunc=0.06", *CONFIDENCE_WEIGHTED],
    "trunc06_fill10": ["fuser.sdf_trunc=0.06", *every_pixel_fused(0.1)],
    "trunc06_fine_fill10": ["fuser.sdf_trunc=0.06", FINE, *every_pixel_fused(0.1)],
    "trunc06_fine_fill03": ["fuser.sdf_trunc=0.06", FINE, *every_pixel_fused(0.03)],
    # no depth for keyframes whose view the last 8 keyframes with depth cover (issue 26)
    "cover95": ["keyframes.skip_covered=0.95"],
    "cover90": ["keyframes.skip_covered=0.9"],
    "cover80": ["keyframes.skip_covered=0.8"],
    "cover90v3": ["keyframes.skip_covered=0.9", "keyframes.coverage_min_views=3"],
    "cover80v3": ["keyframes.skip_covered=0.8", "keyframes.coverage_min_views=3"],
    "cover80v4": ["keyframes.skip_covered=0.8", "keyframes.coverage_min_views=4"],
    # the networks without their frozen traces (the default traces them, jit=true; issue 26)
    "eager": ["completer.jit=false", "mvs.jit=false"],
}
COLUMNS = ("keyframes", "mapped_keyframes", "mesh_fscore", "mesh_precision", "mesh_recall", "mesh_accuracy_m", "mesh_completeness_m", "depth_abs_rel",
           "realtime_factor", "mvs_ms", "latency_p95_s")


def markdown(meta: dict, runs: dict, settings: dict, note: str = "") -> str:
    table = []
    for name, by_seed in runs.items():
        for seed, r in by_seed.items():
            table.append([name, " ".join(settings[name]) or "(default)", seed, *[r.get(c) for c in COLUMNS]])
        fs = [r["mesh_fscore"] for r in by_seed.values() if r.get("mesh_fscore") is not None]
        rtf = [r["realtime_factor"] for r in by_seed.values() if r.get("realtime_factor") is not None]
        row = [f"**{name}**", "mean over seeds", "", *[""] * len(COLUMNS)]
        row[3 + COLUMNS.index("mesh_fscore")] = round(statistics.mean(fs), 4) if fs else None
        row[3 + COLUMNS.index("realtime_factor")] = round(statistics.mean(rtf), 3) if rtf else None
        table.append(row)
    return report_markdown("Speed knobs of the default run (ground-truth poses) and their mesh quality", meta,
                           f"Each run: `python -m smapkit {' '.join(BASE)} dataset.scene_seed=S "
                           "dataset.trajectory_seed=S OVERRIDES`; rows in turn per seed.",
                           markdown_table(["row", "overrides", "seed", *COLUMNS], table), note)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--seeds", default="500,501", help="scene and trajectory seeds (500, 501: validation)")
    ap.add_argument("--work", type=Path, default=None, help="run folders (default: a temporary folder)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per run")
    ap.add_argument("--name", default="knobs", help="file name of the report (NAME.md, NAME.json)")
    add_report_options(ap, "knobs")
    args = ap.parse_args()
    if args.summarise:
        rewrite_report(args.summarise, args.out, args.name, args.note,
                       lambda saved: markdown(saved, saved["runs"], saved["settings"], args.note))
        return
    meta = report_meta(args.note)
    names = args.rows.split(",")
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        raise SystemExit(f"unknown rows {unknown}; rows: {', '.join(ROWS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    work = args.work or Path(tempfile.mkdtemp(prefix="smapkit_knobs_"))
    settings = {n: ROWS[n] for n in names}
    runs: dict[str, dict[int, dict]] = {n: {} for n in names}
    for seed, name in track([(s, n) for s in seeds for n in names], "knobs"):
        data = [f"dataset.scene_seed={seed}", f"dataset.trajectory_seed={seed}"]
        runs[name][seed] = run_once(data + settings[name], work / f"s{seed}_{name}", args.timeout_s)
    write_results(args.out, args.name, {**meta, "settings": settings, "runs": runs, "note": args.note},
                  markdown(meta, runs, settings, args.note))
    print(f"wrote {args.out / (args.name + '.md')}")


if __name__ == "__main__":
    main()
