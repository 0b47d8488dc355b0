"""The paper's tables from smapkit itself: every row is a configuration of the framework, run
through ``smapkit.runner.run`` with a config composed by ``smapkit.config.compose_config``
(the CLI's path), and each run's ``metrics.json`` is collected into the table.

    python benchmarks/tables.py mvs [--quick]        # "MVS depth" (Table 1) and "MVS mesh" (Table 2)
    python benchmarks/tables.py runtime [--quick]    # "Runtime" (Table 7): per-stage ms of the default system
    python benchmarks/tables.py ablation --sweep multirun/DATE/TIME   # "Ablation" (Table 6) from a Hydra sweep
    python benchmarks/tables.py all --quick          # every table on tiny inputs (CI)

Protocol of the MVS tables: ground-truth poses (``tracker=groundtruth``, its simulated sparse
points), the paper's keyframe selection, Open3D TSDF fusion for the mesh, sequential mode.
Rows: ``mvs=planesweep``; the prior alone (``mvs=prior``: the completer's depth passed
through, scored and fused like any MVS depth) of ``completer=interp`` and ``completer=spa``;
``mvs=simplerecon``; ``completer=spa mvs=spa``. A row whose plugin or weights are missing is
a row saying so (its SmapkitError), never dropped.

Data: held-out synthetic scenes (``SYNTHETIC_SEEDS``, fixed here, never used for training or
tuning: the training sets use seeds 0 and 500 of ``smapkit.world.training``) and the shared
real HoloLens frames (``../shared/data/hololens_office``; skipped with a printed reason when
absent). Writes ``tables_<table>[_quick].{json,md}`` into ``--out`` (``benchmarks/results``);
run folders go to ``--work`` (a temporary folder unless given).
"""
from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning idle threads slow a busy CPU

import yaml
from bench_common import RESULTS, ROOT, header, header_markdown, markdown_table, write_results

SYNTHETIC_SEEDS = (1001, 1002, 1003)   # held out: scene and trajectory seed of each sequence
QUICK_SEEDS = (1001,)
HOLOLENS = ROOT.parent / "shared" / "data" / "hololens_office"

DEPTH_COLUMNS = [("AbsDiff", "abs_diff"), ("AbsRel", "abs_rel"), ("SqRel", "sq_rel"), ("RMSE", "rmse"),
                 ("δ<1.05", "delta_1.05"), ("δ<1.10", "delta_1.10"), ("δ<1.25", "delta_1.25"),
                 ("predicted", "valid_pred_fraction")]
MESH_COLUMNS = [("Acc (m)", "accuracy_m"), ("Comp (m)", "completeness_m"), ("Chamfer (m)", "chamfer_m"),
                ("Prec", "precision"), ("Recall", "recall"), ("F-score", "fscore")]
RUNTIME_STAGES = ("tracking", "backend", "selection", "completion", "mvs", "fusion", "meshing")
RUNTIME_TOTALS = ("per_frame", "fps", "realtime_factor")

log = logging.getLogger("benchmarks.tables")


# ---------------------------------------------------------------- configurations


def mvs_rows(quick: bool) -> list[tuple[str, list[str]]]:
    """``(row label, overrides)`` of the MVS tables; quick: small working sizes, few planes."""
    planes = ["mvs.width=128", "mvs.height=96", "mvs.num_planes=16"] if quick else []
    net = ["mvs.height=96"] if quick else []
    comp = ["completer.height=96"] if quick else []
    return [("planesweep", ["completer=interp", "mvs=planesweep", *planes]),
            ("prior alone (completer=interp)", ["completer=interp", "mvs=prior"]),
            ("prior alone (completer=spa)", ["completer=spa", "mvs=prior", *comp]),
            ("simplerecon", ["completer=none", "mvs=simplerecon", *net]),
            ("spa (completer=spa mvs=spa)", ["completer=spa", "mvs=spa", *comp, *net])]


def datasets(quick: bool) -> list[tuple[str, list[str]]]:
    """``(dataset label, overrides)``: held-out synthetic sequences, then the HoloLens frames."""
    size = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=2"] if quick else []
    out = [(f"synthetic seed {s}", ["dataset=synthetic", f"dataset.scene_seed={s}",
                                    f"dataset.trajectory_seed={s}", *size])
           for s in (QUICK_SEEDS if quick else SYNTHETIC_SEEDS)]
    if HOLOLENS.is_dir():
        out.append(("hololens_office", ["dataset=folder", f"dataset.path={HOLOLENS}",
                                        *(["dataset.max_frames=20"] if quick else [])]))
    else:
        print(f"skipping the HoloLens rows: {HOLOLENS} is absent (the shared data folder)")
    return out


def common_overrides(quick: bool) -> list[str]:
    quick_eval = ["evaluation.mesh_samples=20000"] if quick else []
    return ["tracker=groundtruth", "pipeline.parallel=false", "progress.enabled=false", *quick_eval]


# ---------------------------------------------------------------- running one row


def run_row(label: str, dataset: str, overrides: list[str], run_dir: Path) -> dict:
    """Run one configuration into ``run_dir``; a row with ``status`` ok, unavailable (the
    plugin, its weights or the data are missing: the SmapkitError's message) or failed."""
    from smapkit.config import compose_config
    from smapkit.errors import SmapkitError
    from smapkit.runner import run

    row = {"row": label, "dataset": dataset, "overrides": overrides, "run_dir": str(run_dir)}
    print(f"[tables] {dataset} / {label}: python -m smapkit {' '.join(overrides)}", flush=True)
    try:
        cfg = compose_config(overrides)
        run_dir.mkdir(parents=True, exist_ok=True)
        _write_hydra_files(run_dir, cfg, overrides)
        metrics = run(cfg, run_dir)
    except SmapkitError as exc:
        print(f"[tables]   unavailable: {exc}", flush=True)
        return row | {"status": "unavailable", "reason": str(exc)}
    except Exception as exc:  # reported as a row, with the traceback in the run folder
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "error.txt").write_text(traceback.format_exc())
        print(f"[tables]   failed: {type(exc).__name__}: {exc}", flush=True)
        return row | {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
    return row | {"status": "ok", "metrics": _kept(metrics)}


def _write_hydra_files(run_dir: Path, cfg, overrides: list[str]) -> None:
    """``.hydra/overrides.yaml`` and ``config.yaml`` as the CLI writes them, so
    ``python -m smapkit.evaluate RUN_DIR`` and the ablation collector read these runs too."""
    from omegaconf import OmegaConf

    hydra_dir = run_dir / ".hydra"
    hydra_dir.mkdir(parents=True, exist_ok=True)
    (hydra_dir / "overrides.yaml").write_text(yaml.safe_dump(list(overrides)))
    OmegaConf.save(cfg, hydra_dir / "config.yaml")


def _kept(metrics: dict) -> dict:
    keep = ("dataset", "plugins", "frames", "keyframes", "mapped_keyframes", "depth", "depth_fused", "mesh",
            "trajectory", "timing_ms", "memory", "wall_s", "faults")
    out = {k: metrics[k] for k in keep if k in metrics}
    if isinstance(out.get("faults"), dict):
        out["faults"] = {"total": out["faults"].get("total", 0), "counts": out["faults"].get("counts", {})}
    return out


# ---------------------------------------------------------------- tables


def _cells(row: dict, group: str, columns) -> list:
    if row["status"] != "ok":
        return [f"{row['status']}: {row['reason']}"] + [None] * (len(columns) - 1)
    values = row["metrics"].get(group)
    if not values:
        return [f"no {group} scores (no ground truth or no mapped keyframe)"] + [None] * (len(columns) - 1)
    return [values.get(key) for _, key in columns]


def table(title: str, rows: list[dict], group: str, columns) -> dict:
    """A table as JSON: column names, and per row its label, dataset, status and values."""
    return {"title": title, "columns": [c for c, _ in columns], "metrics_group": group,
            "rows": [{"row": r["row"], "dataset": r["dataset"], "status": r["status"],
                      "reason": r.get("reason"), "overrides": r["overrides"],
                      "values": ({k: r["metrics"].get(group, {}).get(k) for _, k in columns}
                                 if r["status"] == "ok" else None)} for r in rows]}


def table_markdown(rows: list[dict], group: str, columns) -> list[str]:
    lines = []
    for ds in dict.fromkeys(r["dataset"] for r in rows):
        sub = [r for r in rows if r["dataset"] == ds]
        lines += [f"**{ds}**", ""]
        lines += markdown_table(["row"] + [c for c, _ in columns],
                                [[r["row"], *_cells(r, group, columns)] for r in sub])
        lines.append("")
    return lines


def bench_mvs(quick: bool, work: Path) -> tuple[dict, str]:
    rows = []
    for ds_label, ds_over in datasets(quick):
        for label, row_over in mvs_rows(quick):
            slug = f"{_slug(ds_label)}/{_slug(label)}"
            rows.append(run_row(label, ds_label, [*ds_over, *common_overrides(quick), *row_over], work / slug))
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
    return result, "\n".join(md)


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


def runtime_rows(quick: bool) -> list[tuple[str, list[str]]]:
    """``(row, overrides)`` of the runtime table: the default system, a sweep over the plane
    sweep's resolution and number of sources (the default is 256x192, 7 sources), and the
    paper's full system (full mode only; a row saying so until its weights exist)."""
    if quick:
        tiny = ["mvs.width=128", "mvs.height=96", "mvs.num_planes=16"]
        return [("default system", tiny), ("default, 2 sources", [*tiny, "mvs.max_sources=2"])]
    return [("default system", []),
            ("default, MVS 128x96", ["mvs.width=128", "mvs.height=96"]),
            ("default, MVS 512x384", ["mvs.width=512", "mvs.height=384"]),
            ("default, 3 sources", ["mvs.max_sources=3"]),
            ("default, 5 sources", ["mvs.max_sources=5"]),
            ("paper system (gtsam_vio + completer=spa + mvs=spa)", ["tracker=gtsam_vio", "completer=spa", "mvs=spa"])]


def bench_runtime(quick: bool, work: Path) -> tuple[dict, str]:
    """The default system (``python -m smapkit`` as shipped, parallel threads) on a held-out
    sequence: per-stage milliseconds, per-frame time, FPS, real-time factor, peak memory."""
    size = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "evaluation.mesh_samples=20000"] \
        if quick else []
    seed = SYNTHETIC_SEEDS[0]
    base = [f"dataset.scene_seed={seed}", f"dataset.trajectory_seed={seed}", "progress.enabled=false", *size]
    rows = [run_row(label, f"synthetic seed {seed}", [*base, *extra], work / "runtime" / _slug(label))
            for label, extra in runtime_rows(quick)]
    timings = [r.get("metrics", {}).get("timing_ms", {}) for r in rows]
    stages = [s for s in RUNTIME_STAGES if any(s in t for t in timings)]
    columns = [*stages, *RUNTIME_TOTALS, "peak_rss_mb"]
    values = [({k: t.get(k) for k in (*stages, *RUNTIME_TOTALS)}
               | {"peak_rss_mb": r["metrics"].get("memory", {}).get("peak_rss_mb")}) if r["status"] == "ok" else None
              for r, t in zip(rows, timings)]
    result = {"tables": {"runtime": {"title": "Runtime", "columns": columns,
                                     "rows": [{"row": r["row"], "dataset": r["dataset"], "status": r["status"],
                                               "reason": r.get("reason"), "overrides": r["overrides"], "values": v}
                                              for r, v in zip(rows, values)]}},
              "runs": rows}
    md = ["## Runtime (Table 7 protocol)", "",
          "The default system (ground-truth tracking, penalty selection, interpolation prior, plane sweep, "
          "Open3D TSDF; parallel threads) on a held-out synthetic sequence, and variants of it. Stage columns are "
          "milliseconds per call as `metrics.json` reports them (tracking per frame; selection, completion, MVS, "
          "fusion per keyframe; meshing per extraction).", ""]
    md += markdown_table(["row", *(f"{s} (ms)" for s in stages), "per frame (ms)", "FPS", "real-time factor",
                          "peak RSS (MB)"],
                         [[r["row"], *v.values()] if v else [r["row"], f"{r['status']}: {r['reason']}",
                                                             *[None] * (len(columns) - 1)]
                          for r, v in zip(rows, values)])
    for r, v in zip(rows, values):
        rtf = v.get("realtime_factor") if v else None
        if rtf is not None:
            md.append(f"\n- {r['row']}: real-time factor {rtf}, " + (
                "faster than real time." if rtf >= 1 else "slower than real time (target: at least 1 on this CPU)."))
    return result, "\n".join(md) + "\n"


# ---------------------------------------------------------------- ablation (Hydra multirun)


def collect_sweep(sweep_dir: Path) -> list[dict]:
    """Rows of a Hydra multirun folder: each job folder (``N_<overrides>/``) with its
    ``.hydra/overrides.yaml`` and ``metrics.json`` (a job without metrics.json is a row
    saying so). ``swept`` holds the overrides that differ between the jobs."""
    import json

    sweep_dir = Path(sweep_dir)
    jobs = sorted((p for p in sweep_dir.iterdir() if (p / ".hydra" / "overrides.yaml").is_file()),
                  key=lambda p: (int(p.name.split("_")[0]) if p.name.split("_")[0].isdigit() else 1 << 30, p.name))
    if not jobs:
        from smapkit.errors import SmapkitError
        raise SmapkitError(f"{sweep_dir}: no job folders with .hydra/overrides.yaml (is it a Hydra multirun folder?)")
    overrides = {p: list(yaml.safe_load((p / ".hydra" / "overrides.yaml").read_text()) or []) for p in jobs}
    common = set.intersection(*(set(o) for o in overrides.values()))
    rows = []
    for p in jobs:
        swept = [o for o in overrides[p] if o not in common]
        row = {"row": " ".join(swept) or p.name, "job": p.name, "overrides": overrides[p], "swept": swept,
               "dataset": "sweep", "run_dir": str(p)}
        metrics_file = p / "metrics.json"
        if not metrics_file.is_file():
            rows.append(row | {"status": "failed", "reason": f"no metrics.json in {p.name} (the job failed or was cut)"})
            continue
        metrics = json.loads(metrics_file.read_text())
        if "error" in metrics:
            rows.append(row | {"status": "failed", "reason": metrics["error"], "metrics": _kept(metrics)})
        else:
            rows.append(row | {"status": "ok", "metrics": _kept(metrics)})
    return rows


def ablation_report(rows: list[dict], sweep_dir: Path) -> tuple[dict, str]:
    columns = DEPTH_COLUMNS[:4] + DEPTH_COLUMNS[6:7] + MESH_COLUMNS[2:3] + MESH_COLUMNS[5:]
    result = {"sweep": str(sweep_dir), "runs": rows,
              "tables": {"ablation_depth": table("Ablation depth", rows, "depth", DEPTH_COLUMNS),
                         "ablation_mesh": table("Ablation mesh", rows, "mesh", MESH_COLUMNS)}}
    lines = []
    for r in rows:
        if r["status"] != "ok":
            lines.append([r["row"], f"{r['status']}: {r['reason']}"] + [None] * (len(columns) - 1))
            continue
        d, m = r["metrics"].get("depth", {}), r["metrics"].get("mesh", {})
        lines.append([r["row"], *(d.get(k) for _, k in columns[:5]), *(m.get(k) for _, k in columns[5:])])
    md = ["## Ablation (Table 6 protocol)", "", f"Jobs of the Hydra multirun sweep `{sweep_dir}` (one row per "
          "job; the row names the overrides that differ between jobs).", ""]
    md += markdown_table(["job", *(c for c, _ in columns)], lines)
    return result, "\n".join(md) + "\n"


def run_quick_sweep(work: Path) -> Path:
    """A tiny two-job sweep through the real CLI (``-m``, joblib launcher); returns its folder."""
    sweep = work / "sweep"
    cmd = [sys.executable, "-m", "smapkit", "-m", "mvs.num_planes=12,16", "hydra/launcher=joblib",
           "hydra.launcher.n_jobs=1", f"hydra.sweep.dir={sweep}", "tracker=groundtruth", "pipeline.parallel=false",
           f"dataset.scene_seed={QUICK_SEEDS[0]}", f"dataset.trajectory_seed={QUICK_SEEDS[0]}",
           "dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "mvs.width=128", "mvs.height=96",
           "evaluation.mesh_samples=20000", "progress.enabled=false"]
    print("[tables] sweep:", " ".join(cmd[1:]), flush=True)
    done = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
    (work / "sweep_console.txt").write_text(done.stdout + done.stderr)
    if done.returncode != 0:
        from smapkit.errors import SmapkitError
        raise SmapkitError(f"the quick sweep failed with status {done.returncode}: "
                           f"{(done.stderr.strip().splitlines() or ['?'])[-1]} (console: {work / 'sweep_console.txt'})")
    return sweep


# ---------------------------------------------------------------- command line


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")


def _report(name: str, title: str, meta: dict, result: dict, body: str, out: Path, quick: bool) -> None:
    result = {**meta, "quick": quick, **result}
    md = "\n".join([f"# {title}", "", *header_markdown(meta), "",
                    *(["Quick mode: tiny inputs (128x96, 2 s, 16 planes), so the numbers only show that the code "
                       "runs; the full tables come from the same command without `--quick`.", ""] if quick else []),
                    body])
    if not quick:
        md += _pictures(result.get("runs", []), out, f"tables_{name}")
    paths = write_results(out, f"tables_{name}{'_quick' if quick else ''}", result, md)
    print(md)
    print("wrote", *map(str, paths))


def _pictures(rows: list[dict], out: Path, folder: str) -> str:
    """Copy each finished run's ``mesh.png`` (the fused mesh from a fixed viewpoint) and
    ``trajectory.png`` beside the report; the Markdown lines that show them."""
    lines = []
    for r in rows:
        run_dir = Path(r.get("run_dir", ""))
        if r["status"] != "ok" or not (run_dir / "mesh.png").is_file():
            continue
        dst = out / folder
        dst.mkdir(parents=True, exist_ok=True)
        stem = _slug(f"{r['dataset']}_{r['row']}")
        shutil.copyfile(run_dir / "mesh.png", dst / f"{stem}_mesh.png")
        lines.append(f"| {r['dataset']} | {r['row']} | ![mesh]({folder}/{stem}_mesh.png) |")
    if not lines:
        return ""
    return "\n".join(["", "## Fused meshes (fixed viewpoint)", "", "| data | row | mesh |", "|---|---|---|", *lines, ""])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("table", choices=("mvs", "runtime", "ablation", "all"))
    p.add_argument("--quick", action="store_true", help="tiny inputs (one seed, 128x96, 2 s, 20 HoloLens frames)")
    p.add_argument("--out", type=Path, default=RESULTS, help="where the JSON and Markdown go")
    p.add_argument("--work", type=Path, default=None, help="where the run folders go (default: a temporary folder)")
    p.add_argument("--sweep", type=Path, default=None,
                   help="ablation: a Hydra multirun folder to collect (quick without it: a tiny 2-job sweep is run)")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if a.table == "ablation" and a.sweep is None and not a.quick:
        p.error("ablation needs --sweep DIR (a multirun folder), or --quick to run a tiny sweep")
    meta = header()
    temporary = a.work is None
    work = Path(tempfile.mkdtemp(prefix="smapkit-tables-")) if temporary else a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    from smapkit.errors import SmapkitError
    try:
        if a.table in ("mvs", "all"):
            result, body = bench_mvs(a.quick, work / "mvs")
            _report("mvs", "MVS depth and mesh tables", meta, result, body, a.out, a.quick)
        if a.table in ("runtime", "all"):
            result, body = bench_runtime(a.quick, work)
            _report("runtime", "Runtime table", meta, result, body, a.out, a.quick)
        if a.table == "all" and a.sweep is None and not a.quick:
            print("skipping the ablation table: give --sweep DIR (run the sweep first, see the README)")
        elif a.table in ("ablation", "all"):
            sweep = a.sweep.resolve() if a.sweep else run_quick_sweep(work)
            result, body = ablation_report(collect_sweep(sweep), sweep)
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
