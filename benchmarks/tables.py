"""The paper's tables from smapkit itself: every row is a configuration of the framework, run
through ``smapkit.mapping.runner.run`` with a config composed by ``smapkit.mapping.config.compose_config``
(the CLI's path), and each run's ``metrics.json`` is collected into the table.

    python benchmarks/tables.py mvs [--quick]        # "MVS depth" (Table 1) and "MVS mesh" (Table 2)
    python benchmarks/tables.py mapping [--quick]    # "Mapping system" (Tables 3-5): VIO/VO + MVS + fusion, 3 runs each
    python benchmarks/tables.py runtime [--quick]    # "Runtime" (Table 7): per-stage ms of the default system (GT poses)
    python benchmarks/tables.py ablation [--quick]   # "Ablation" (Table 6): its Hydra multirun sweeps, collected
    python benchmarks/tables.py ablation --sweep multirun/DATE/TIME   # collect a sweep you ran (e.g. on SLURM)
    python benchmarks/tables.py all --quick          # every table on tiny inputs (CI)

Protocol of the MVS tables: ground-truth poses (``tracker=groundtruth``, its simulated sparse
points), the paper's keyframe selection, Open3D TSDF fusion for the mesh, sequential mode.
Rows: ``mvs=planesweep``; the prior alone (``mvs=prior``: the completer's depth passed
through, scored and fused like any MVS depth) of ``completer=interp`` and ``completer=spa``;
``mvs=simplerecon``; ``completer=spa mvs=spa``; and ``spa`` adapted to each sequence by
``python -m smapkit.adapt`` (self-supervised, the sequence's images, poses and sparse points
only; then mapped with the adapted weights). A row whose weights file does not exist is
"unavailable" (``weights not trained: ...``); any other error, a broken weights file included,
is a "failed" row with its reason; no row is dropped.

Data: held-out synthetic scenes (``SYNTHETIC_SEEDS``, fixed here, never used for training or
tuning: the training sets use seeds 0 and 500 of ``smapkit.world.training``) and the shared
real HoloLens frames (``../shared/data/hololens_office``; skipped with a printed reason when
absent). Writes ``tables_<table>[_quick].{json,md}`` into ``--out`` (``benchmarks/results``)
and the pictures into ``<out>/<table>[_quick]/``; run folders go to ``--work`` (a temporary
folder unless given).

``--rows KEYS`` runs only some rows (comma-separated keys, ``networks``: the rows that need
trained weights, ``classical``: the others) and merges them into the committed report of the
same table, keeping its other rows; e.g. after new weights land:
``python benchmarks/tables.py mvs --rows networks`` (benchmarks/README.md gives each table's command).
The mapping table lives in ``table_mapping.py``, the ablation sweeps in ``table_ablation.py``, the row harness in ``table_runs.py``, the
pictures in ``table_pictures.py``.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning idle threads slow a busy CPU

from bench_common import RESULTS, ROOT, header, header_markdown, markdown_table, progress, track, write_results
import table_runs
from table_ablation import ablation_blocks, ablation_report, collect_sweep, run_sweep
from table_mapping import FULL, QUICK, mapping_report, mapping_rows, run_mapping
from table_pictures import add_pictures, pictures_markdown
from table_runs import (DEPTH_COLUMNS, MESH_COLUMNS, RowSpec, kept, merge_runs, not_run_rows, order_like, run_row,
                        select_rows, slug, table, table_markdown)

SYNTHETIC_SEEDS = (1001, 1002, 1003)   # held out: scene and trajectory seed of each sequence
QUICK_SEEDS = (1001,)
HOLOLENS = ROOT.parent / "shared" / "data" / "hololens_office"
HOLOLENS_LABEL = "hololens_office"   # its dataset label in the MVS tables

#: the runtime rows' tracker: ground-truth poses, as the rows labelled "default" were measured
#: (a row's own ``tracker=`` comes later and wins: the paper system's gtsam_vio)
RUNTIME_BASE = ["tracker=groundtruth"]
RUNTIME_STAGES = ("tracking", "backend", "selection", "completion", "mvs", "fusion", "meshing")
RUNTIME_TOTALS = ("per_frame", "fps", "realtime_factor")

log = logging.getLogger("benchmarks.tables")


# ---------------------------------------------------------------- configurations


# ---------------------------------------------------------------- MVS tables (1-2)


def mvs_rows(quick: bool) -> list[RowSpec]:
    """The MVS tables' rows; quick: small working sizes, few planes."""
    planes = ["mvs.width=128", "mvs.height=96", "mvs.num_planes=16"] if quick else []
    net = ["mvs.height=96"] if quick else []
    comp = ["completer.height=96"] if quick else []
    adapt_steps = 5 if quick else 150
    return [RowSpec("planesweep", "planesweep", ["completer=interp", "mvs=planesweep", *planes]),
            RowSpec("prior_interp", "prior alone (completer=interp)", ["completer=interp", "mvs=prior"]),
            RowSpec("prior_spa", "prior alone (completer=spa)", ["completer=spa", "mvs=prior", *comp], network=True),
            RowSpec("simplerecon", "simplerecon", ["completer=none", "mvs=simplerecon", *net], network=True),
            RowSpec("spa", "spa (completer=spa mvs=spa)", ["completer=spa", "mvs=spa", *comp, *net], network=True),
            RowSpec("spa_fine", "spa + full-size fine stage (mvs=spa_fine)",
                    ["completer=spa", "mvs=spa_fine", *comp, *net], network=True),
            RowSpec("spa_checked", "spa + photometric check (mvs=spa_checked, the default)",
                    ["completer=spa", "mvs=spa_checked", *comp, *net], network=True),
            RowSpec("spa_adapted", f"spa adapted (python -m smapkit.adapt, {adapt_steps} steps)",
                    ["completer=spa", "mvs=spa", *comp, *net, f"adapt.steps={adapt_steps}"], network=True)]


def datasets(quick: bool, duration_s: float | None = None) -> list[tuple[str, list[str]]]:
    """``(dataset label, overrides)``: held-out synthetic sequences, then the HoloLens frames."""
    size = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=2"] if quick else \
        ([f"dataset.duration_s={duration_s:g}"] if duration_s else [])
    out = [(f"synthetic seed {s}", ["dataset=synthetic", f"dataset.scene_seed={s}",
                                    f"dataset.trajectory_seed={s}", *size])
           for s in (QUICK_SEEDS if quick else SYNTHETIC_SEEDS)]
    if HOLOLENS.is_dir():
        out.append((HOLOLENS_LABEL, ["dataset=folder", f"dataset.path={HOLOLENS}",
                                        *(["dataset.max_frames=20"] if quick else [])]))
    else:
        print(f"skipping the HoloLens rows: {HOLOLENS} is absent (the shared data folder)")
    return out


def common_overrides(quick: bool) -> list[str]:
    quick_eval = ["evaluation.mesh_samples=20000"] if quick else []
    return ["tracker=groundtruth", "pipeline.parallel=false", "progress.enabled=false", *quick_eval]


#: quick mode runs only these rows on the real frames (the classical peer and the default):
#: the synthetic seed runs every row, so the quick table still shows that each row's code runs
QUICK_REAL_ROWS = ("planesweep", "spa_checked")


def mvs_runs_on(dataset: str, spec: RowSpec, quick: bool) -> bool:
    """Whether the MVS tables run row ``spec`` on ``dataset`` (quick: the real frames only
    ``QUICK_REAL_ROWS``)."""
    return not (quick and dataset == HOLOLENS_LABEL and spec.key not in QUICK_REAL_ROWS)


def mvs_runs(specs: list[RowSpec], sets: list[tuple[str, list[str]]], quick: bool) -> list[tuple[str, list[str], RowSpec]]:
    """``(dataset label, dataset overrides, row)`` of every run of the MVS tables, dataset by dataset."""
    return [(label, over, spec) for label, over in sets for spec in specs if mvs_runs_on(label, spec, quick)]


def run_mvs(specs: list[RowSpec], quick: bool, work: Path, duration_s: float | None = None) -> list[dict]:
    rows, runs = [], mvs_runs(specs, datasets(quick, duration_s), quick)
    with progress(len(runs), "MVS table") as shown:
        for ds_label, ds_over, spec in runs:
            rows.append(run_row(spec.label, ds_label, [*ds_over, *common_overrides(quick), *spec.overrides],
                                work / slug(ds_label) / spec.key, key=spec.key))
            shown.update()
    return rows


def mvs_report(rows: list[dict], quick: bool) -> tuple[dict, list[str]]:
    depth = table("MVS depth", rows, "depth", DEPTH_COLUMNS)
    mesh = table("MVS mesh", rows, "mesh", MESH_COLUMNS)
    result = {"protocol": "tracker=groundtruth (simulated sparse points), keyframes=penalty, fuser=open3d, "
                          "sequential; held-out synthetic seeds " + ", ".join(map(str, QUICK_SEEDS if quick else SYNTHETIC_SEEDS)),
              "tables": {"mvs_depth": depth, "mvs_mesh": mesh}, "runs": rows}
    md = ["## MVS depth (Table 1 protocol)", "",
          "Ground-truth poses, simulated sparse points, each row's keyframe depth against the ground-truth "
          "depth (Eigen et al.); `predicted` is the share of pixels with a depth.", ""]
    md += table_markdown(rows, "depth", DEPTH_COLUMNS)
    md += ["## MVS mesh (Table 2 protocol)", "",
           "The same runs' depth fused by the TSDF (`fuser=open3d`), scored against the ground-truth surface "
           "(synthetic: the scene mesh; HoloLens: a 1 cm fusion of its sensor depth) at 5 cm.", ""]
    md += table_markdown(rows, "mesh", MESH_COLUMNS)
    md += _shortfalls(rows)
    return result, md


def _shortfalls(rows: list[dict]) -> list[str]:
    """Where the paper's pattern (SPA ahead of SimpleRecon) cannot be checked or does not hold, in words."""
    notes = []
    for ds in dict.fromkeys(r["dataset"] for r in rows):
        by = {r["row"]: r for r in rows if r["dataset"] == ds}
        spa, sr = by.get("spa (completer=spa mvs=spa)"), by.get("simplerecon")
        if not spa or not sr:
            continue
        if spa["status"] != "ok" or sr["status"] != "ok":
            notes.append(f"- {ds}: SPA vs SimpleRecon cannot be compared yet (a row is {spa['status']} / {sr['status']}).")
        else:
            a, b = spa["metrics"].get("depth", {}).get("abs_rel"), sr["metrics"].get("depth", {}).get("abs_rel")
            if a is not None and b is not None:
                notes.append(f"- {ds}: SPA AbsRel {a:.4f} vs SimpleRecon {b:.4f}: "
                             + ("SPA ahead, as in the paper." if a < b else "SPA NOT ahead (the paper's pattern fails)."))
    return (["## Against the paper's pattern", "", *notes, ""] if notes else [])


# ---------------------------------------------------------------- runtime (Table 7)


COVERED = ["keyframes.skip_covered=0.8", "keyframes.coverage_min_views=3"]   # chosen on rooms 500, 501 (knobs.py)


def runtime_rows(quick: bool) -> list[RowSpec]:
    """The runtime table's rows, on ground-truth poses (``RUNTIME_BASE``) unless a row names
    its tracker: the default system's depth and fusion (as shipped: ``completer=spa``,
    ``mvs=spa_checked``), a sweep over its MVS working resolution and number of sources
    (default 256x192, 7 sources), one depth worker instead of two, no depth for keyframes whose
    view is covered (``keyframes.skip_covered``), live use (``+experiment=live``: frames at the
    camera's rate, the oldest queued keyframe dropped when mapping falls behind; its real-time
    factor is at most 1 by construction), the classical system without weights, and the paper's
    full system (``gtsam_vio``, the default tracker), as shipped (its tracker in a process of
    its own), with the tracker in the pipeline's process, covered and live."""
    if quick:
        tiny = ["completer.height=96", "mvs.height=96"]
        return [RowSpec("default", "default system, ground-truth poses", tiny, network=True),
                RowSpec("default_2src", "default, ground-truth poses, 2 sources", [*tiny, "mvs.max_sources=2"],
                        network=True)]
    return [RowSpec("default", "default system, ground-truth poses", [], network=True),
            RowSpec("default_unmapped", "default, ground-truth poses, freed memory given back to the kernel "
                    "(pipeline.keep_freed_memory=false)", ["pipeline.keep_freed_memory=false"], network=True),
            RowSpec("default_1worker", "default, ground-truth poses, one depth worker", ["pipeline.depth_workers=1"],
                    network=True),
            RowSpec("default_128", "default, ground-truth poses, MVS 128x96", ["mvs.width=128", "mvs.height=96"],
                    network=True),
            RowSpec("default_512", "default, ground-truth poses, MVS 512x384", ["mvs.width=512", "mvs.height=384"],
                    network=True),
            RowSpec("default_3src", "default, ground-truth poses, 3 sources", ["mvs.max_sources=3"], network=True),
            RowSpec("default_5src", "default, ground-truth poses, 5 sources", ["mvs.max_sources=5"], network=True),
            RowSpec("default_covered", "default, ground-truth poses, no depth for covered keyframes (skip_covered 0.8, "
                    "3 views)", COVERED, network=True),
            RowSpec("default_live", "default, ground-truth poses, live (+experiment=live)", ["+experiment=live"],
                    network=True),
            RowSpec("default_live_covered", "default, ground-truth poses, live, no depth for covered keyframes",
                    ["+experiment=live", *COVERED], network=True),
            RowSpec("classical", "classical system (ground-truth poses, completer=interp mvs=planesweep, no weights)",
                    ["completer=interp", "mvs=planesweep"]),
            RowSpec("paper", "paper system (gtsam_vio + completer=spa + mvs=spa)",
                    ["tracker=gtsam_vio", "completer=spa", "mvs=spa"], network=True),
            RowSpec("vio_default", "default system as shipped (gtsam_vio + completer=spa + mvs=spa_checked)",
                    ["tracker=gtsam_vio"], network=True),
            RowSpec("vio_before_start", "default system with the tracker's start as before the fifteenth session "
                    "(every scale hypothesis, first keyframes' depth deferred)",
                    ["tracker=gtsam_vio", "tracker.init_absolute_if_unbracketed=false",
                     "tracker.init_scale_tolerance=0.001", "tracker.refine_early_depth=false"], network=True),
            RowSpec("vio_serial_start", "default system as shipped, the tracker's start solved in its process alone "
                    "(tracker.init_parallel=false)", ["tracker=gtsam_vio", "tracker.init_parallel=false"], network=True),
            RowSpec("vio_read_inline", "default system as shipped, frames read inline by the tracking loop "
                    "(pipeline.read_ahead=0)", ["tracker=gtsam_vio", "pipeline.read_ahead=0"], network=True),
            RowSpec("vio_eager", "default system as shipped, networks run eagerly (completer.jit=false mvs.jit=false)",
                    ["tracker=gtsam_vio", "completer.jit=false", "mvs.jit=false"], network=True),
            RowSpec("vio_unmapped", "default system as shipped, freed memory given back to the kernel "
                    "(pipeline.keep_freed_memory=false)", ["tracker=gtsam_vio", "pipeline.keep_freed_memory=false"],
                    network=True),
            RowSpec("vio_inprocess", "default system as shipped, tracker in the pipeline's process "
                    "(pipeline.tracker_process=false)", ["tracker=gtsam_vio", "pipeline.tracker_process=false"],
                    network=True),
            RowSpec("vio_covered", "default system as shipped, no depth for covered keyframes",
                    ["tracker=gtsam_vio", *COVERED], network=True),
            RowSpec("vio_live", "default system as shipped, live (+experiment=live)",
                    ["tracker=gtsam_vio", "+experiment=live"], network=True)]


def run_runtime(specs: list[RowSpec], quick: bool, work: Path) -> list[dict]:
    """The rows (``python -m smapkit tracker=groundtruth ...``, parallel threads) on a held-out sequence."""
    size = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "evaluation.mesh_samples=20000"] \
        if quick else []
    seed = SYNTHETIC_SEEDS[0]
    base = [*RUNTIME_BASE, f"dataset.scene_seed={seed}", f"dataset.trajectory_seed={seed}", "progress.enabled=false",
            *size]
    return [run_row(s.label, f"synthetic seed {seed}", [*base, *s.overrides], work / "runtime" / s.key, key=s.key)
            for s in track(specs, "runtime table")]


def _round(x, digits: int = 4):
    return None if x is None else round(float(x), digits)


def runtime_report(rows: list[dict]) -> tuple[dict, list[str]]:
    """Per-stage milliseconds, per-frame time, FPS, real-time factor and peak memory per row."""
    timings = [r.get("metrics", {}).get("timing_ms", {}) for r in rows]
    stages = [s for s in RUNTIME_STAGES if any(s in t for t in timings)]
    columns = [*stages, *RUNTIME_TOTALS, "peak_rss_mb", "latency_p95_s", "keyframes", "mapped_keyframes",
               "dropped_keyframes", "mesh_fscore"]
    values = [({k: t.get(k) for k in (*stages, *RUNTIME_TOTALS)}
               | {"peak_rss_mb": r["metrics"].get("memory", {}).get("peak_rss_mb"),
                  "latency_p95_s": (r["metrics"].get("latency") or {}).get("p95_s"),
                  "keyframes": r["metrics"].get("keyframes"), "mapped_keyframes": r["metrics"].get("mapped_keyframes"),
                  "dropped_keyframes": (r["metrics"].get("backlog") or {}).get("dropped_keyframes"),
                  "mesh_fscore": _round((r["metrics"].get("mesh") or {}).get("fscore"))})
              if r["status"] == "ok" else None
              for r, t in zip(rows, timings)]
    result = {"tables": {"runtime": {"title": "Runtime", "columns": columns,
                                     "rows": [{"row": r["row"], "dataset": r["dataset"], "status": r["status"],
                                               "reason": r.get("reason"), "overrides": r["overrides"], "values": v}
                                              for r, v in zip(rows, values)]}},
              "runs": rows}
    md = ["## Runtime (Table 7 protocol)", "",
          "The default system with ground-truth poses (`tracker=groundtruth`, penalty selection, completer=spa, "
          "mvs=spa_checked: SPA-MVSNet and its photometric check, Open3D TSDF; parallel threads; the shipped default "
          "tracks with gtsam_vio, as the paper system row does) on a held-out synthetic sequence, and variants of it. "
          "Stage columns are "
          "milliseconds per call as `metrics.json` reports them (tracking per frame; selection, completion, MVS, "
          "fusion per keyframe; meshing per extraction); latency is frame-to-map (a frame read, or in the live rows "
          "captured, to its keyframe fused); keyframes made, mapped and dropped (live rows); mesh F at 5 cm, scored "
          "against the ground truth the mapped keyframes saw, so rows that map fewer keyframes are scored on less of "
          "the room.", ""]
    md += markdown_table(["row", *(f"{s} (ms)" for s in stages), "per frame (ms)", "FPS", "real-time factor",
                          "peak RSS (MB)", "latency p95 (s)", "keyframes", "mapped", "dropped", "mesh F"],
                         [[r["row"], *v.values()] if v else [r["row"], f"{r['status']}: {r['reason']}",
                                                             *[None] * (len(columns) - 1)]
                          for r, v in zip(rows, values)])
    md.append("")
    for r, v in zip(rows, values):
        rtf = v.get("realtime_factor") if v else None
        if rtf is not None:
            md.append(f"- {r['row']}: real-time factor {rtf}, " + (
                "faster than real time." if rtf >= 1 else "slower than real time (target: at least 1 on this CPU)."))
    return result, md + [""]


# ---------------------------------------------------------------- command line


def _report(name: str, title: str, meta: dict, result: dict, body: list[str], out: Path, quick: bool,
            pictures: list[str] = ()) -> None:
    result = {**meta, "quick": quick, **result}
    md = [f"# {title}", "", *header_markdown(meta), "",
          *(["Quick mode: tiny inputs (low resolution, seconds-long sequences, few planes), so the numbers only show "
             "that the code runs; the full tables come from the same command without `--quick`.", ""] if quick else []),
          *body, *pictures]
    paths = write_results(out, f"tables_{name}{'_quick' if quick else ''}", result, "\n".join(md))
    print("\n".join(md))
    print("wrote", *map(str, paths))


def _settings_check(previous: dict, settings: dict, stem: str) -> None:
    old = previous.get("settings")
    if old is not None and {k: old.get(k) for k in settings} != json.loads(json.dumps(settings)):
        from smapkit.core.errors import SmapkitError
        raise SmapkitError(f"--rows merges into {stem}.json, made with settings {old}; these are {settings}: "
                           "use the same --seeds/--runs/--duration/--depth-cap, or run every row (no --rows)")


def _one_table(name: str, title: str, specs_all: list[RowSpec], run_fn, report_fn, a, meta: dict,
               settings: dict, trajectories: bool, picture_rows=lambda rows: rows,
               runs_on=lambda dataset, spec: True) -> None:
    """Run the chosen rows of one table, merge them into the committed report with ``--rows``,
    draw the pictures of the runs made now and write the report (``runs_on``: see
    :func:`table_runs.not_run_rows`)."""
    stem = f"tables_{name}{'_quick' if a.quick else ''}"
    previous = json.loads((a.out / f"{stem}.json").read_text()) if (a.rows and (a.out / f"{stem}.json").is_file()) else {}
    if a.rows:
        _settings_check(previous, settings, stem)
    specs = select_rows(specs_all, a.rows)
    rows = [r | {"made_by": {k: meta[k] for k in ("command", "date", "commit")}} for r in run_fn(specs)]
    try:
        gt_meshes = add_pictures(picture_rows(rows), a.out, name + ("_quick" if a.quick else ""), trajectories)
    except Exception as exc:  # the tables matter more than their pictures
        print(f"[tables] pictures failed: {type(exc).__name__}: {exc}", flush=True)
        gt_meshes = {}
    if a.rows:
        before = {k: previous.get(k) for k in ("command", "date", "commit")}
        kept_rows = [r if r.get("made_by") else r | {"made_by": before}
                     for r in previous.get("runs", []) if r["status"] != "not run"]
        rows = merge_runs(kept_rows, rows)
        rows = order_like(rows + not_run_rows(rows, specs_all, name + _flags(a), runs_on), specs_all)
        gt_meshes = {**previous.get("pictures", {}), **gt_meshes}
    result, body = report_fn(rows)
    result |= {"settings": settings, "pictures": gt_meshes, "rows_run": a.rows or "all"}
    _report(name, title, meta, result, made_by(rows) + body, a.out, a.quick,
            pictures_markdown(picture_rows(rows), gt_meshes))


def _flags(a) -> str:
    """The options a ``--rows`` run into the same report must repeat (its settings)."""
    flags = [" --quick" if a.quick else "", f" --seeds {a.seeds}" if a.seeds else "",
             f" --runs {a.runs}" if a.runs else "", f" --duration {a.duration:g}" if a.duration else "",
             f" --depth-cap {a.depth_cap:g}" if a.depth_cap != 3.0 else ""]
    return "".join(flags)


def made_by(rows: list[dict]) -> list[str]:
    """When a report merges rows of several commands (``--rows``), the command, date and commit of each."""
    makers = list(dict.fromkeys(json.dumps(r["made_by"], sort_keys=True) for r in rows if r.get("made_by")))
    if len(makers) < 2:
        return []
    lines = ["Rows of this report come from several commands (each row's `made_by` in the JSON):", ""]
    for m in map(json.loads, makers):
        lines.append(f"- `{m['command']}` ({m['date']}, commit {m['commit']}): "
                     + ", ".join(dict.fromkeys(r["row"] for r in rows if r.get("made_by") == m)))
    return lines + [""]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("table", choices=("mvs", "mapping", "runtime", "ablation", "all"))
    p.add_argument("--quick", action="store_true", help="tiny inputs (one seed, low resolution, seconds-long sequences)")
    p.add_argument("--rows", default=None,
                   help="only these rows (comma-separated keys, or networks / classical), merged into the committed report")
    p.add_argument("--out", type=Path, default=RESULTS, help="where the JSON, Markdown and pictures go")
    p.add_argument("--work", type=Path, default=None, help="where the run folders go (default: a temporary folder)")
    p.add_argument("--sweep", type=Path, nargs="+", default=None,
                   help="ablation: Hydra multirun folders to collect, one block each (without it the table's sweeps run)")
    p.add_argument("--seeds", default=None, help="mapping: held-out seeds, comma-separated (default %s)"
                   % ",".join(map(str, FULL["seeds"])))
    p.add_argument("--runs", type=int, default=None, help=f"mapping: runs per configuration (default {FULL['runs']})")
    p.add_argument("--duration", type=float, default=None,
                   help=f"seconds per synthetic sequence (mapping default {FULL['duration_s']:g}; mvs default: the dataset's 15)")
    p.add_argument("--budget-s", type=float, default=None,
                   help="wall-clock seconds after which no further run starts (those rows say 'skipped')")
    p.add_argument("--depth-cap", type=float, default=3.0,
                   help="mapping: score depth within this many metres (the paper's EuRoC 3 m); 0: no cap")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    meta = header()
    if a.budget_s:
        table_runs.DEADLINE[:] = [time.monotonic() + a.budget_s]
    temporary = a.work is None
    work = Path(tempfile.mkdtemp(prefix="smapkit-tables-")) if temporary else a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    from smapkit.core.errors import SmapkitError
    try:
        size = dict(QUICK if a.quick else FULL)
        if a.seeds:
            size["seeds"] = tuple(int(s) for s in a.seeds.split(","))
        if a.runs:
            size["runs"] = a.runs
        if a.duration and not a.quick:
            size["duration_s"] = a.duration
        if min(size["seeds"]) < 1000:
            p.error("--seeds: held-out seeds are 1000 or more (lower seeds are training/tuning seeds)")
        if a.table in ("mvs", "all"):
            _one_table("mvs", "MVS depth and mesh tables", mvs_rows(a.quick),
                       lambda specs: run_mvs(specs, a.quick, work / "mvs", None if a.quick else a.duration),
                       lambda rows: mvs_report(rows, a.quick), a, meta,
                       {"duration_s": None if a.quick else a.duration}, trajectories=False,
                       runs_on=lambda dataset, spec: mvs_runs_on(dataset, spec, a.quick))
        if a.table in ("mapping", "all"):
            cap = a.depth_cap or None
            settings = {**size, "seeds": list(size["seeds"]), "difficulties": list(size["difficulties"]),
                        "depth_cap_m": cap}
            first = size["seeds"][0]
            _one_table("mapping", "Mapping system table", mapping_rows(a.quick),
                       lambda specs: run_mapping(specs, size, cap, a.quick, work / "mapping"),
                       lambda rows: mapping_report(rows, mapping_rows(a.quick), settings), a, meta, settings,
                       trajectories=True,
                       picture_rows=lambda rows: [r for r in rows if r.get("run") == 0 and r.get("seed") == first])
        if a.table in ("runtime", "all"):
            _one_table("runtime", "Runtime table", runtime_rows(a.quick),
                       lambda specs: run_runtime(specs, a.quick, work), runtime_report, a, meta, {}, trajectories=False,
                       picture_rows=lambda rows: [])
        if a.table in ("ablation", "all"):
            if a.sweep:
                blocks = [(str(d), d.resolve(), collect_sweep(d.resolve())) for d in a.sweep]
            else:
                blocks = []
                for i, (title, swept) in enumerate(track(ablation_blocks(a.quick), "ablation table", "sweep")):
                    sweep = run_sweep(work / "ablation" / f"sweep{i}", swept, a.quick, a.duration)
                    blocks.append((title, sweep, collect_sweep(sweep)))
            result, body = ablation_report(blocks)
            _report("ablation", "Ablation table", meta, result, body, a.out, a.quick)
    except SmapkitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if temporary:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
