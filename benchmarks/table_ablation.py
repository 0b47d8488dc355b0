"""The "Ablation" table (the paper's Table 6 protocol) for ``benchmarks/tables.py ablation``.

Every block is one Hydra multirun sweep through the real CLI (``python -m smapkit -m ...``,
joblib launcher), and the table is collected from the sweep's job folders (each job's
``.hydra/overrides.yaml`` and ``metrics.json``); ``--sweep DIR`` collects a sweep a user ran
(for instance on a cluster with ``hydra/launcher=submitit_slurm``) instead.

Blocks, as the paper's table has them, on the MVS-alone protocol (``+experiment=mvs_alone``:
ground-truth poses, simulated sparse points, completion + SPA-MVSNet) on one held-out
synthetic sequence (``ABLATION_SEED``, never trained or tuned on):

* architecture: the shipped ``mvs=spa``, then SimpleRecon and SPA-MVSNet at the presets'
  budget (``mvs=simplerecon_ablation``, ``mvs=spa_ablation``) and each preset of ``conf/mvs/``
  (DGCV vs plain CV, the interval lambda, where and how many completion maps are fused), all
  trained alike by ``benchmarks/ablation_weights.py``, and beyond the paper ``mvs=spa_zncc``
  (a ZNCC channel in the cost volume) at the same budget; a preset whose weights are not trained
  yet is a row saying so (its job's error line);
* sparse-point noise at inference: the paper's five noise settings (``tracker=groundtruth_noise1``
  .. ``5``) with the shipped weights (trained with setting 1).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import yaml
from bench_common import markdown_table
from table_runs import DEPTH_COLUMNS, MESH_COLUMNS, kept, short, table

ABLATION_SEED = 1001   # held out: scene and trajectory seed of the sweeps' sequence
ARCHITECTURE_PRESETS = ("spa_dgcv_l002", "spa_dgcv_l004", "spa_dgcv_l0075", "spa_cv_dec5", "spa_cv_enc5",
                        "spa_cv_both5", "spa_dgcv_enc4", "spa_dgcv_enc5", "spa_dgcv_dec4", "spa_dgcv_both5")
BUDGET_REFERENCES = ("simplerecon_ablation", "spa_ablation")   # the baseline and SPA at the presets' budget
BEYOND_PAPER_PRESETS = ("spa_zncc",)   # levers of the issue on learned depth, trained at the same budget
PAPER_NOISE_ABSDIFF = (0.0696, 0.0763, 0.0825, 0.0850, 0.0897)   # the paper's Table 6, noise settings 1-5 (ScanNet)
COLUMNS = DEPTH_COLUMNS[:4] + DEPTH_COLUMNS[6:7] + MESH_COLUMNS[2:3] + MESH_COLUMNS[5:]


def ablation_blocks(quick: bool) -> list[tuple[str, list[str]]]:
    """``(block title, swept overrides)``: quick is a tiny two-job sweep (the code path only)."""
    if quick:
        return [("Quick sweep (code path only)", ["mvs.max_sources=2,3"])]
    noise = ",".join(f"groundtruth_noise{i}" for i in range(1, 6))
    return [("Architecture (shipped mvs=spa; then every row trained at one budget, benchmarks/ablation_weights.py)",
             ["mvs=" + ",".join(("spa",) + BUDGET_REFERENCES + ARCHITECTURE_PRESETS + BEYOND_PAPER_PRESETS)]),
            ("Sparse-point noise at inference (networks trained with setting 1)", [f"tracker={noise}"])]


def sequence_overrides(quick: bool, duration_s: float | None) -> list[str]:
    size = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "mvs.width=128", "mvs.height=96",
            "evaluation.mesh_samples=20000"] if quick else [f"dataset.duration_s={duration_s or 8:g}"]
    return [f"dataset.scene_seed={ABLATION_SEED}", f"dataset.trajectory_seed={ABLATION_SEED}", *size]


def run_sweep(sweep_dir: Path, swept: list[str], quick: bool, duration_s: float | None) -> Path:
    """One block's sweep through the CLI into ``sweep_dir``; the console goes beside it.
    Failed jobs are rows of the table; only a sweep that made no job folder is an error."""
    base = ["tracker=groundtruth"] if quick else ["+experiment=mvs_alone"]
    cmd = [sys.executable, "-m", "smapkit", "-m", *base, *swept, "hydra/launcher=joblib", "hydra.launcher.n_jobs=1",
           f"hydra.sweep.dir={sweep_dir}", "pipeline.parallel=false", "progress.enabled=false",
           *sequence_overrides(quick, duration_s)]
    print("[tables] sweep:", " ".join(cmd[1:]), flush=True)
    sweep_dir.parent.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(cmd, cwd=sweep_dir.parent, capture_output=True, text=True)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    (sweep_dir / "console.txt").write_text(done.stdout + done.stderr)
    if not any(sweep_dir.glob("*/.hydra/overrides.yaml")):
        from smapkit.core.errors import SmapkitError
        raise SmapkitError(f"the sweep {' '.join(swept)} made no job (status {done.returncode}): "
                           f"{(done.stderr.strip().splitlines() or ['?'])[-1]} (console: {sweep_dir / 'console.txt'})")
    return sweep_dir


def collect_sweep(sweep_dir: Path) -> list[dict]:
    """Rows of a Hydra multirun folder: each job folder (``N_<overrides>/``) with its
    ``.hydra/overrides.yaml`` and ``metrics.json``; a job without metrics.json is a row saying
    so, with the last error line of its log. ``swept`` holds the overrides that differ between
    the jobs."""
    sweep_dir = Path(sweep_dir)
    jobs = sorted((p for p in sweep_dir.iterdir() if (p / ".hydra" / "overrides.yaml").is_file()),
                  key=lambda p: (int(p.name.split("_")[0]) if p.name.split("_")[0].isdigit() else 1 << 30, p.name))
    if not jobs:
        from smapkit.core.errors import SmapkitError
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
            rows.append(row | {"status": "failed", "reason": _last_error(p) or f"no metrics.json in {p.name}"})
            continue
        metrics = json.loads(metrics_file.read_text())
        if "error" in metrics:
            rows.append(row | {"status": "failed", "reason": metrics["error"], "metrics": kept(metrics)})
        else:
            rows.append(row | {"status": "ok", "metrics": kept(metrics)})
    return rows


def _last_error(job_dir: Path) -> str:
    """The last ERROR line of a job's log (Hydra writes ``<job name>.log``), without its prefix."""
    for log_file in sorted(job_dir.glob("*.log")):
        errors = [line for line in log_file.read_text(errors="replace").splitlines() if "ERROR" in line]
        if errors:
            return errors[-1].split("ERROR", 1)[1].lstrip(" -]:")
    return ""


def ablation_report(blocks: list[tuple[str, Path, list[dict]]]) -> tuple[dict, list[str]]:
    """``blocks``: (title, sweep folder, rows) -> (JSON result, Markdown lines)."""
    result = {"blocks": [{"title": t, "sweep": str(s), "runs": rows,
                          "tables": {"ablation_depth": table(f"{t}: depth", rows, "depth", DEPTH_COLUMNS),
                                     "ablation_mesh": table(f"{t}: mesh", rows, "mesh", MESH_COLUMNS)}}
                         for t, s, rows in blocks]}
    md = ["## Ablation (Table 6 protocol)", "",
          "Each block is one Hydra multirun sweep (one row per job; the row names the overrides that differ "
          "between its jobs). Depth against the ground truth of the keyframes; mesh at 5 cm.", ""]
    for title, sweep_dir, rows in blocks:
        lines = []
        for r in rows:
            if r["status"] != "ok":
                lines.append([r["row"], f"{r['status']}: {short(r['reason'])}"] + [None] * (len(COLUMNS) - 1))
                continue
            d, m = r["metrics"].get("depth", {}), r["metrics"].get("mesh", {})
            lines.append([r["row"], *(d.get(k) for _, k in COLUMNS[:5]), *(m.get(k) for _, k in COLUMNS[5:])])
        md += [f"### {title}", "", f"Sweep folder: `{sweep_dir}`", ""]
        md += markdown_table(["job", *(c for c, _ in COLUMNS)], lines) + [""] + block_words(rows)
    return result, md


def block_words(rows: list[dict]) -> list[str]:
    """What a reader should take from a block, in words: failed jobs, and for the noise
    settings how our AbsDiff grows against the paper's."""
    words = []
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        words.append(f"{len(failed)} of {len(rows)} jobs have no numbers (each row says why).")
    noise = {int(o.rsplit("noise", 1)[1]): r for r in rows if r["status"] == "ok"
             for o in r["swept"] if o.startswith("tracker=groundtruth_noise")}
    if 1 in noise and len(noise) > 1:
        base = noise[1]["metrics"]["depth"]["abs_diff"]
        ours = ", ".join(f"{k}: x{noise[k]['metrics']['depth']['abs_diff'] / base:.2f}" for k in sorted(noise) if k > 1)
        paper = ", ".join(f"{k}: x{PAPER_NOISE_ABSDIFF[k - 1] / PAPER_NOISE_ABSDIFF[0]:.2f}"
                          for k in sorted(noise) if 1 < k <= len(PAPER_NOISE_ABSDIFF))
        worst = max(noise[k]["metrics"]["depth"]["abs_diff"] / base for k in noise)
        verdict = "degrades mildly, as the paper's" if worst <= 1.5 else "degrades far more than the paper's"
        words.append(f"AbsDiff relative to noise setting 1, ours: {ours}; the paper's (ScanNet): {paper}. "
                     f"Our network {verdict}.")
    return words + ([""] if words else [])
