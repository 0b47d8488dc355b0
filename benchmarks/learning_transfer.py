"""Does held-out AbsDiff carry over to what the targets score, and how far must it fall?

    python benchmarks/learning_transfer.py --val /root/campaign/val \
        --revs b1288c0,dc930d0,75df0a2,de0e598,c6facae,30efe6a,a9f163e,69f654a,512cb26,917f581,03bbaf1 \
        --cpu-hours 23.5 --work /tmp/lt

The campaign chooses and extrapolates on one number, the held-out AbsDiff of the validation
tuples (``learning_budget.py``); issue 24's targets are other numbers: the network alone's
AbsDiff and mesh F on the held-out synthetic seeds and on the real HoloLens frames, against plane
sweep's. This script measures each shipped ``weights/spa.pt`` of the git history (``--revs``:
the commits that changed it) at today's code, side by side in one run:

- its held-out AbsDiff on the validation tuples (``python -m smapkit.train +model=spa
  train.init=FILE data.val=VAL data.val_tuples=128 train.steps=0``);
- the MVS table's network-alone row (``completer=spa mvs=spa``, ground-truth poses and simulated
  sparse points, ``tables.py``'s datasets, 4 s synthetic sequences) with that file: keyframe
  AbsDiff and mesh F per dataset.

Per dataset and metric it fits the line of the scored value against the held-out AbsDiff over
the files, and reads off the held-out AbsDiff at which that line meets plane sweep's value
(``tables_mvs.json``): the held-out level each target needs, if the trend of the lineage so far
holds. With ``--cpu-hours`` (the newest file's cumulative budget, from the model card) it turns
that level into CPU-hours at the campaign's measured gain per doubling
(``learning_budget_campaign.json``, ``--gain-curve``). A line that never meets its target (a
scored value that does not improve with held-out AbsDiff, or meets it only below zero) says that
training on this data alone will not get there. The scored datasets are read, never chosen on.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench_common import RESULTS, ROOT, add_report_options, markdown_table, progress, report_markdown, report_meta, \
    rewrite_report, write_results
from table_runs import run_row, slug
from tables import common_overrides, datasets

SWEEP_ROW = "planesweep"
METRICS = {"abs_diff": ("depth", "abs_diff", "lower"), "fscore": ("mesh", "fscore", "higher")}


def shipped_file(rev: str, work: Path) -> Path:
    """``weights/spa.pt`` as commit ``rev`` has it, written to ``work/spa_<rev>.pt``; ``rev``
    itself when it is a weights file (a campaign export not shipped)."""
    if rev.endswith(".pt") and Path(rev).is_file():
        return Path(rev)
    out = work / f"spa_{rev}.pt"
    if not out.is_file():
        blob = subprocess.run(["git", "show", f"{rev}:weights/spa.pt"], cwd=ROOT, capture_output=True, check=False)
        if blob.returncode != 0:
            raise SystemExit(f"git show {rev}:weights/spa.pt: {blob.stderr.decode().strip()}")
        out.write_bytes(blob.stdout)
    return out


def held_out(weights: Path, val: Path, tuples: int, run_dir: Path) -> float:
    """Held-out AbsDiff of ``weights`` on the first ``tuples`` validation tuples of ``val``."""
    history = run_dir / "history.json"
    if not history.is_file():
        cmd = [sys.executable, "-m", "smapkit.train", "+model=spa", f"model.completion_weights={weights}",
               f"train.init={weights}", f"data.train={val}", f"data.val={val}", f"data.val_tuples={tuples}",
               "train.steps=0", "train.threads=1", f"hydra.run.dir={run_dir}"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    return float(json.loads(history.read_text())["val"][-1]["abs_diff"])


def sweep_values(tables_mvs: dict) -> dict[tuple[str, str], float]:
    """``{(dataset, metric): plane sweep's value}`` from the MVS tables."""
    out = {}
    for table, (group, key, _) in (("mvs_depth", METRICS["abs_diff"]), ("mvs_mesh", METRICS["fscore"])):
        for r in tables_mvs["tables"][table]["rows"]:
            if r["row"] == SWEEP_ROW and r.get("status") == "ok" and r["values"].get(key) is not None:
                out[(r["dataset"], key)] = float(r["values"][key])
    return out


def fit_target(held: list[float], scored: list[float], target: float, better: str) -> dict:
    """Least-squares line ``scored = slope * held + intercept`` over the files, and the held-out
    AbsDiff ``needed`` at which it meets ``target`` (None when the line never improves towards it
    as held-out AbsDiff falls, or meets it only at a held-out AbsDiff of zero or less)."""
    x, y = np.asarray(held, float), np.asarray(scored, float)
    slope, intercept = np.polyfit(x, y, 1)
    r = float(np.corrcoef(x, y)[0, 1]) if x.std() > 0 and y.std() > 0 else float("nan")
    improves = slope > 0 if better == "lower" else slope < 0     # held-out AbsDiff falling moves it towards better
    needed = (target - intercept) / slope if improves and slope != 0 else None
    return {"slope": round(float(slope), 4), "intercept": round(float(intercept), 4), "r": round(r, 3),
            "needed_abs_diff": None if needed is None or needed <= 0 else round(float(needed), 4)}


def cpu_hours_for(needed: float | None, now_abs_diff: float, now_cpu_hours: float | None, gain: float | None):
    """CPU-hours at which the campaign's line (``gain`` metres of held-out AbsDiff per doubling)
    reaches ``needed``; the newest file's budget when it is already there."""
    if needed is None or now_cpu_hours is None or not gain or gain <= 0:
        return None
    return round(now_cpu_hours * 2.0 ** max(0.0, (now_abs_diff - needed) / gain), 1)


def gain_per_doubling(path: Path, curve: str) -> float | None:
    if not path.is_file():
        return None
    rows = [r for r in json.loads(path.read_text())["rows"] if r["curve"] == curve]
    return float(rows[0]["gain_per_doubling"]) if rows and rows[0].get("gain_per_doubling") else None


def plot(files: list[dict], fits: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = sorted({(f["dataset"], f["metric"]) for f in fits})
    fig, axes = plt.subplots(2, max(1, len(keys) // 2 + len(keys) % 2), figsize=(3.4 * max(1, (len(keys) + 1) // 2), 6.4),
                             squeeze=False)
    for ax, (ds, metric) in zip(axes.T.flat, keys):
        pts = [(f["held_out_abs_diff"], f["scored"][ds][metric]) for f in files if f["scored"].get(ds, {}).get(metric) is not None]
        fit = next(f for f in fits if (f["dataset"], f["metric"]) == (ds, metric))
        xs = np.array([p[0] for p in pts])
        ax.plot(xs, [p[1] for p in pts], "o")
        grid = np.linspace(0.0, xs.max() * 1.05, 50)
        ax.plot(grid, fit["slope"] * grid + fit["intercept"], "-", lw=1)
        ax.axhline(fit["plane_sweep"], color="k", ls="--", lw=1)
        ax.set_title(f"{ds}: {metric}", fontsize=8)
        ax.set_xlabel("held-out AbsDiff (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render(result: dict) -> str:
    files = result["files"]
    labels = sorted({ds for f in files for ds in f["scored"]})
    cols = ["rev", "held-out AbsDiff"] + [f"{ds} {m}" for ds in labels for m in METRICS]
    rows = [[f["rev"], f["held_out_abs_diff"]] + [f["scored"].get(ds, {}).get(m) for ds in labels for m in METRICS]
            for f in files]
    fit_cols = ["dataset", "metric", "plane_sweep", "newest", "slope", "intercept", "r", "needed_abs_diff", "cpu_hours"]
    table = (markdown_table(cols, rows) + ["", "Per target: the line over the files and the held-out AbsDiff where it "
                                           "meets plane sweep's value (empty: never, on this line).", ""]
             + markdown_table(fit_cols, [[f[c] for c in fit_cols] for f in result["fits"]]))
    how = (f"Each file: `git show REV:weights/spa.pt`, its held-out AbsDiff on {result['val_tuples']} tuples of "
           f"`{result['val']}`, then the MVS table's network-alone row with it (`completer=spa mvs=spa "
           f"mvs.weights=FILE completer.weights=FILE`, ground-truth poses, {result['duration_s']:g} s synthetic "
           f"sequences). `cpu_hours`: the newest file's {result['cpu_hours']} cumulative CPU-hours doubled "
           f"(needed - newest held-out) / {result['gain_per_doubling']} times (the campaign's gain per doubling, "
           f"`{result['gain_curve']}`). Plot: `{result['name']}.png`.")
    return report_markdown("Held-out AbsDiff against the targets' numbers, over the shipped files", result, how,
                           table, result.get("note", ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--revs", default="", help="comma-separated commits whose weights/spa.pt to measure (or .pt files), "
                                                "oldest first")
    ap.add_argument("--val", type=Path, help="the validation export (python -m smapkit.world.training --seed 500)")
    ap.add_argument("--val-tuples", type=int, default=128)
    ap.add_argument("--duration", type=float, default=4.0, help="seconds of each synthetic sequence (tables.py mvs)")
    ap.add_argument("--cpu-hours", type=float, default=None, help="the newest file's cumulative CPU-hours (model card)")
    ap.add_argument("--gain-curve", default="spa_joint9", help="row of learning_budget_campaign.json")
    ap.add_argument("--work", type=Path, default=Path("/tmp/smapkit_learning_transfer"))
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--name", default="learning_transfer")
    add_report_options(ap, "learning_transfer")
    a = ap.parse_args(argv)
    if a.summarise:
        rewrite_report(a.summarise, a.out, a.name, a.note, render)
        return 0
    revs = [r for r in a.revs.split(",") if r]
    if len(revs) < 2 or a.val is None or not a.val.is_dir():
        raise SystemExit("give --revs (two or more commits) and --val (a validation export folder)")
    a.work.mkdir(parents=True, exist_ok=True)
    sets = datasets(False, a.duration)
    files = []
    with progress(len(revs), "shipped files", unit="file") as shown:
        for rev in revs:
            weights = shipped_file(rev, a.work)
            tag = Path(rev).stem if rev.endswith(".pt") else rev
            entry = {"rev": tag, "held_out_abs_diff": round(held_out(weights, a.val, a.val_tuples, a.work / f"val_{tag}"), 4),
                     "scored": {}}
            for label, over in sets:
                row = run_row("spa", label, [*over, *common_overrides(False), "completer=spa", "mvs=spa",
                                             f"mvs.weights={weights}", f"completer.weights={weights}"],
                              a.work / tag / slug(label))
                if row["status"] == "ok":
                    entry["scored"][label] = {m: round(float(row["metrics"][g][k]), 4) for m, (g, k, _) in METRICS.items()}
            files.append(entry)
            shown.update()
    sweep = sweep_values(json.loads((RESULTS / "tables_mvs.json").read_text()))
    gain_path = RESULTS / "learning_budget_campaign.json"
    gain = gain_per_doubling(gain_path, a.gain_curve)
    newest = files[-1]["held_out_abs_diff"]
    fits = []
    for label, _ in sets:
        for metric, (_, key, better) in METRICS.items():
            pts = [(f["held_out_abs_diff"], f["scored"][label][metric]) for f in files if label in f["scored"]]
            if len(pts) < 2 or (label, key) not in sweep:
                continue
            fit = fit_target([p[0] for p in pts], [p[1] for p in pts], sweep[(label, key)], better)
            fits.append({"dataset": label, "metric": metric, "plane_sweep": round(sweep[(label, key)], 4),
                         "newest": pts[-1][1], **fit,
                         "cpu_hours": cpu_hours_for(fit["needed_abs_diff"], newest, a.cpu_hours, gain)})
    meta = report_meta(a.note)
    result = {**meta, "name": a.name, "val": str(a.val), "val_tuples": a.val_tuples, "duration_s": a.duration,
              "cpu_hours": a.cpu_hours, "gain_curve": f"{gain_path.name}: {a.gain_curve}", "gain_per_doubling": gain,
              "files": files, "fits": fits, "note": a.note}
    write_results(a.out, a.name, result, render(result))
    plot(files, fits, a.out / f"{a.name}.png")
    print(f"wrote {a.out / a.name}.json/.md/.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
