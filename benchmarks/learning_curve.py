"""Held-out validation of a training run against its cumulative budget (steps, samples, CPU-hours).

    python benchmarks/learning_curve.py RUN/history.json --name spa_campaign \
        --offset-steps 3250 --offset-cpu-hours 2.48 --threads 1

Reads the ``history.json`` that ``python -m smapkit.train`` writes into its ``train.out_dir``
(``train``: an entry every few steps with the training seconds since the previous entry; ``val``: the held-out metrics
at each validation step) and writes ``benchmarks/results/learning_curve_<name>.json``, ``.md``
and ``.png``: AbsDiff and AbsRel on the held-out tuples against the cumulative CPU-hours
(logged step seconds x ``--threads``, plus ``--offset-cpu-hours`` spent before the run
resumed) and the cumulative steps (plus ``--offset-steps``). The offsets are the budget of
the weights the run started from (the model card's cumulative figures), so that one plot
spans every session of a campaign.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench_common import RESULTS, markdown_table, report_markdown, report_meta, write_results


def curve(history: dict, offset_steps: int, offset_cpu_hours: float, threads: int, batch: int) -> list[dict]:
    """One row per validation: cumulative step, samples and CPU-hours, and its metrics."""
    seconds = sorted((int(e["step"]), float(e["seconds"])) for e in history.get("train", []) if "seconds" in e)
    rows = []
    for v in sorted(history.get("val", []), key=lambda e: int(e["step"])):
        step = int(v["step"])
        logged = sum(s for st, s in seconds if st <= step)   # each entry: the seconds since the previous one
        rows.append({"run_step": step, "step": offset_steps + step, "samples": (offset_steps + step) * batch,
                     "cpu_hours": round(offset_cpu_hours + logged * threads / 3600.0, 3),
                     "abs_diff": round(float(v["abs_diff"]), 4), "abs_rel": round(float(v["abs_rel"]), 4),
                     "delta_1.25": round(float(v["delta_1.25"]), 4)})
    return rows


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    x = [r["cpu_hours"] for r in rows]
    ax.plot(x, [r["abs_diff"] for r in rows], "o-", label="AbsDiff (m)")
    best = min(rows, key=lambda r: r["abs_diff"])
    ax.annotate(f"best {best['abs_diff']:.4f}", (best["cpu_hours"], best["abs_diff"]), textcoords="offset points",
                xytext=(0, -14), ha="center", fontsize=8)
    ax.set_xlabel("cumulative CPU-hours")
    ax.set_ylabel("held-out AbsDiff (m)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("history", type=Path, help="history.json of a smapkit.train run")
    ap.add_argument("--name", required=True, help="report name: learning_curve_<name>")
    ap.add_argument("--offset-steps", type=int, default=0, help="steps of the weights the run started from")
    ap.add_argument("--offset-cpu-hours", type=float, default=0.0, help="CPU-hours spent on them before")
    ap.add_argument("--threads", type=int, default=1, help="train.threads of the run (CPU-hours = seconds x threads)")
    ap.add_argument("--batch", type=int, default=4, help="train.batch_size of the run")
    ap.add_argument("--note", default="", help="what the curve says, in words")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    history = json.loads(a.history.read_text())
    rows = curve(history, a.offset_steps, a.offset_cpu_hours, a.threads, a.batch)
    if not rows:
        raise SystemExit(f"{a.history}: no validation entries (the run validates every train.val_every steps)")
    name = f"learning_curve_{a.name}"
    meta = report_meta(a.note)
    columns = ["run_step", "step", "samples", "cpu_hours", "abs_diff", "abs_rel", "delta_1.25"]
    table = markdown_table(columns, [[r[c] for c in columns] for r in rows])
    how = (f"Validation of `{a.history}` on its held-out tuples; cumulative figures include "
           f"{a.offset_steps} steps and {a.offset_cpu_hours:g} CPU-hours before the run; "
           f"batch {a.batch}, {a.threads} thread(s). Plot: `{name}.png`.")
    a.out.mkdir(parents=True, exist_ok=True)
    plot(rows, a.out / f"{name}.png", f"{a.name}: held-out AbsDiff against CPU-hours")
    write_results(a.out, name, {**meta, "rows": rows, "note": a.note},
                  report_markdown(f"Learning curve: {a.name}", meta, how, table, a.note))
    print(f"wrote {a.out / name}.json/.md/.png")


if __name__ == "__main__":
    main()
