"""How many CPU-hours would each learned-depth lever need to reach the MVS targets?

    python benchmarks/learning_budget.py --curves spa_campaign,spa_fine_full,spa_ema \
        --reference-curve spa_ema --reference-step 500

Reads the committed learning curves (``benchmarks/results/learning_curve_<name>.json``, made
by ``benchmarks/learning_curve.py``) and the MVS table (``tables_mvs.json``), and writes
``benchmarks/results/learning_budget.{json,md,png}``:

- the target: the network alone must reach plane sweep's AbsDiff on every held-out synthetic
  seed of the MVS table, so its error must shrink to ``min over seeds (plane sweep / network)``
  of today's (the network row: ``--network``, ``mvs=spa`` or ``mvs=spa_fine``); applied to the
  held-out AbsDiff of the file that row ran (the reference curve's validation of that file,
  ``--reference-step``) it is a held-out AbsDiff to reach;
- per curve, the least-squares line of held-out AbsDiff against log2(cumulative CPU-hours)
  (its rows with CPU-hours > 0): the gain per doubling of the budget, and the CPU-hours at
  which that line reaches the target (none when the curve did not improve);
- with ``--at-budget H``, each curve's AbsDiff H CPU-hours after its first validation: levers
  that start from one file compared at one budget;
- the CPU-hours that the peer's sample budget (SimpleRecon: 1.76M samples, ``--peer-samples``)
  takes at each run's measured samples per CPU-hour.

An extrapolation of a few noisy points, not a promise: it says which levers are worth more
compute and roughly how much, so that budget decisions are measured.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from bench_common import RESULTS, markdown_table, report_markdown, report_meta, write_results

NETWORK_ROWS = {"spa": "spa (completer=spa mvs=spa)",                     # the MVS table's network-alone rows
                "spa_fine": "spa + full-size fine stage (mvs=spa_fine)"}
NETWORK_ROW = NETWORK_ROWS["spa"]
SWEEP_ROW = "planesweep"


def target_ratio(tables_mvs: dict, network_row: str = NETWORK_ROW) -> tuple[float, dict[str, float]]:
    """``(min ratio, {dataset: plane sweep AbsDiff / network AbsDiff})`` over the synthetic
    datasets of the MVS depth table, for the network row ``network_row``."""
    by = {}
    for r in tables_mvs["tables"]["mvs_depth"]["rows"]:
        if r.get("status") == "ok" and r["dataset"].startswith("synthetic"):
            by.setdefault(r["dataset"], {})[r["row"]] = float(r["values"]["abs_diff"])
    ratios = {d: v[SWEEP_ROW] / v[network_row] for d, v in sorted(by.items()) if SWEEP_ROW in v and network_row in v}
    if not ratios:
        raise SystemExit(f"tables_mvs.json: no synthetic dataset with both rows {SWEEP_ROW!r} and {network_row!r}")
    return min(ratios.values()), ratios


def at_budget(rows: list[dict], hours: float) -> float | None:
    """Held-out AbsDiff ``hours`` CPU-hours after the curve's first validation, linearly
    interpolated between its validations; None when the curve stops before that."""
    pts = [(float(r["cpu_hours"]), float(r["abs_diff"])) for r in rows]
    start = pts[0][0]
    for (h0, v0), (h1, v1) in zip(pts, pts[1:]):
        if h0 - start <= hours <= h1 - start:
            return v0 if h1 == h0 else v0 + (v1 - v0) * (hours - (h0 - start)) / (h1 - h0)
    return pts[0][1] if hours == 0 else None


def extrapolate(rows: list[dict], target: float | None) -> dict:
    """Fit ``abs_diff = a + b log2(cpu_hours)`` to ``rows`` (those with cpu_hours > 0).

    Returns ``gain_per_doubling`` (-b, m), ``fit_at_last`` (m, at the last row's CPU-hours),
    ``doublings`` and ``cpu_hours_to_target`` (None when the gain is not positive; 0 doublings
    and the last row's CPU-hours when the fit is already at the target; both None without a
    target), and ``points`` used."""
    pts = [(float(r["cpu_hours"]), float(r["abs_diff"])) for r in rows if float(r["cpu_hours"]) > 0]
    if len(pts) < 2:
        return {"points": len(pts), "gain_per_doubling": None, "fit_at_last": None, "doublings": None,
                "cpu_hours_to_target": None}
    x = np.log2([h for h, _ in pts])
    y = np.array([v for _, v in pts])
    b, a = np.polyfit(x, y, 1)
    last_h = max(h for h, _ in pts)
    at_last = float(a + b * math.log2(last_h))
    gain = float(-b)
    out = {"points": len(pts), "gain_per_doubling": round(gain, 5), "fit_at_last": round(at_last, 4)}
    if target is None:
        return {**out, "doublings": None, "cpu_hours_to_target": None}
    if at_last <= target:
        return {**out, "doublings": 0.0, "cpu_hours_to_target": last_h}
    if gain <= 0:
        return {**out, "doublings": None, "cpu_hours_to_target": None}
    doublings = (at_last - target) / gain
    return {**out, "doublings": round(doublings, 1), "cpu_hours_to_target": last_h * 2.0 ** min(doublings, 1000.0)}


def samples_per_cpu_hour(rows: list[dict]) -> float | None:
    """The run's training samples per CPU-hour (between its first and last validation)."""
    a, b = rows[0], rows[-1]
    hours = float(b["cpu_hours"]) - float(a["cpu_hours"])
    return (int(b["samples"]) - int(a["samples"])) / hours if hours > 0 else None


def fmt_hours(h: float | None, points: int = 2) -> str:
    if points < 2:
        return "too few validations to fit"
    if h is None:
        return "never at the measured rate (no gain)"
    return f"{h:.3g}" if h < 1e6 else f"10^{math.log10(h):.0f}"


def plot(curves: dict[str, list[dict]], target: float | None, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for name, rows in curves.items():
        pts = [(r["cpu_hours"], r["abs_diff"]) for r in rows if r["cpu_hours"] > 0]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=name)
    if target is not None:
        ax.axhline(target, color="k", ls="--", lw=1, label=f"target {target:.3f} m")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("cumulative CPU-hours (log2)")
    ax.set_ylabel("held-out AbsDiff (m)")
    ax.set_title("learned-depth levers against the MVS target", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--curves", required=True, help="comma-separated learning-curve names (learning_curve_<name>.json)")
    ap.add_argument("--reference-curve", default="",
                    help="a curve with a validation of the file the MVS table's network row (--network) ran; "
                         "without it no target is set (the levers at one budget only, --at-budget)")
    ap.add_argument("--reference-step", type=int, default=0,
                    help="the run step of that validation (the file the MVS table's network rows ran)")
    ap.add_argument("--network", choices=sorted(NETWORK_ROWS), default="spa",
                    help="the MVS table's network-alone row the target is set from (the reference file's row)")
    ap.add_argument("--at-budget", type=float, default=0.0,
                    help="also report each curve's AbsDiff this many CPU-hours after its first validation "
                         "(the levers compared at one budget)")
    ap.add_argument("--name", default="learning_budget", help="file name of the report (NAME.md, .json, .png)")
    ap.add_argument("--peer-samples", type=int, default=1_760_000, help="the peer's training samples (SimpleRecon)")
    ap.add_argument("--note", default="", help="what the table says, in words")
    ap.add_argument("--results", type=Path, default=RESULTS, help="where the curves and tables_mvs.json are")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    names = [n for n in a.curves.split(",") if n]

    def load(name: str) -> list[dict]:
        path = a.results / f"learning_curve_{name}.json"
        if not path.is_file():
            raise SystemExit(f"{path}: no such learning curve (python benchmarks/learning_curve.py ... --name {name})")
        return json.loads(path.read_text())["rows"]

    curves = {n: load(n) for n in names}
    if not a.reference_curve and a.at_budget <= 0:
        raise SystemExit("give --reference-curve (a target), --at-budget (one budget), or both")
    target = reference = ratio = None
    ratios = {}
    if a.reference_curve:
        matches = [r for r in load(a.reference_curve) if int(r["run_step"]) == a.reference_step]
        if not matches:
            raise SystemExit(f"learning_curve_{a.reference_curve}: no validation at run step {a.reference_step}")
        reference = float(matches[0]["abs_diff"])
        ratio, ratios = target_ratio(json.loads((a.results / "tables_mvs.json").read_text()), NETWORK_ROWS[a.network])
        target = reference * ratio
    rows = []
    for name, curve_rows in curves.items():
        fit = extrapolate(curve_rows, target)
        rate = samples_per_cpu_hour(curve_rows)
        best = min(curve_rows, key=lambda r: r["abs_diff"])
        after = at_budget(curve_rows, a.at_budget) if a.at_budget > 0 else None
        rows.append({"curve": name, "validations": len(curve_rows), "cpu_hours_measured": curve_rows[-1]["cpu_hours"],
                     "best_abs_diff": best["abs_diff"], "start_abs_diff": curve_rows[0]["abs_diff"],
                     "abs_diff_at_budget": None if after is None else round(after, 4),
                     "change_at_budget_pct": None if after is None else round(100 * (after / curve_rows[0]["abs_diff"] - 1), 1),
                     **fit,
                     "cpu_hours_to_target_text": fmt_hours(fit["cpu_hours_to_target"], fit["points"]),
                     "samples_per_cpu_hour": None if rate is None else round(rate),
                     "peer_budget_cpu_hours": None if not rate else round(a.peer_samples / rate)})
    meta = report_meta(a.note)
    columns = ["curve", "validations", "cpu_hours_measured", "best_abs_diff", "gain_per_doubling", "fit_at_last",
               "doublings", "cpu_hours_to_target_text", "samples_per_cpu_hour", "peer_budget_cpu_hours"]
    if target is None:
        columns = [c for c in columns if c not in ("doublings", "cpu_hours_to_target_text")]
    if a.at_budget > 0:
        columns[4:4] = ["start_abs_diff", "abs_diff_at_budget", "change_at_budget_pct"]
    table = markdown_table(columns, [[r[c] for c in columns] for r in rows])
    how = ((f"Target: plane sweep's AbsDiff on every held-out synthetic seed of `tables_mvs.json` "
            f"(plane sweep / `{NETWORK_ROWS[a.network]}`: {', '.join(f'{d} {v:.3f}' for d, v in ratios.items())}; "
            f"the smallest, {ratio:.3f}, binds) times that file's held-out AbsDiff ({reference:.4f}, "
            f"`{a.reference_curve}` at run step {a.reference_step}) = {target:.4f} m on the held-out tuples. "
            if target is not None else "No target (no --reference-curve). ")
           + f"Per curve: least squares of AbsDiff on "
           f"log2(cumulative CPU-hours) over its validations with CPU-hours > 0"
           + ("; `doublings` of the budget from its last point to the target at that gain" if target is not None else "")
           + f". `peer_budget_cpu_hours`: {a.peer_samples:,} samples at the run's "
           f"samples per CPU-hour. Plot: `{a.name}.png`."
           + (f" `abs_diff_at_budget`: each curve {a.at_budget:g} CPU-hours after its first validation (linear "
              f"between validations; empty where the curve is shorter), `change_at_budget_pct` against that first "
              f"validation: the levers at one budget." if a.at_budget > 0 else ""))
    a.out.mkdir(parents=True, exist_ok=True)
    plot(curves, target, a.out / f"{a.name}.png")
    result = {**meta, "target_abs_diff": None if target is None else round(target, 4), "reference_abs_diff": reference, "ratio": ratio,
              "ratios": ratios, "network_row": NETWORK_ROWS[a.network], "at_budget_cpu_hours": a.at_budget,
              "rows": rows, "note": a.note}
    write_results(a.out, a.name, result,
                  report_markdown("CPU-hours each learned-depth lever needs to reach the MVS target", meta, how, table,
                                  a.note))
    print(f"wrote {a.out / a.name}.json/.md/.png" + ("" if target is None else f": target {target:.4f} m"))


if __name__ == "__main__":
    main()
