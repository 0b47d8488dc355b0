"""Running and collecting the rows of ``benchmarks/tables.py``: one row is one configuration
of the framework, run through ``smapkit.mapping.runner.run`` with a config composed by
``smapkit.mapping.config.compose_config`` (the CLI's path); its ``metrics.json`` groups become the
row's values. Also: choosing rows (``--rows``), merging a partial re-run into a committed
report, and the Markdown of a metrics table.
"""
from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from bench_common import markdown_table

# the metrics.json keys of the depth and mesh columns, as (column, key)
DEPTH_COLUMNS = [("AbsDiff", "abs_diff"), ("AbsRel", "abs_rel"), ("SqRel", "sq_rel"), ("RMSE", "rmse"),
                 ("δ<1.05", "delta_1.05"), ("δ<1.10", "delta_1.10"), ("δ<1.25", "delta_1.25"),
                 ("predicted", "valid_pred_fraction")]
MESH_COLUMNS = [("Acc (m)", "accuracy_m"), ("Comp (m)", "completeness_m"), ("Chamfer (m)", "chamfer_m"),
                ("Prec", "precision"), ("Recall", "recall"), ("F-score", "fscore")]


@dataclass(frozen=True)
class RowSpec:
    """A row of a table: ``key`` (for ``--rows``), label, overrides, and whether it needs
    trained network weights (``completer=spa``, ``mvs=spa``, ``mvs=simplerecon``)."""

    key: str
    label: str
    overrides: list[str] = field(default_factory=list)
    network: bool = False


def select_rows(specs: list[RowSpec], wanted: str | None) -> list[RowSpec]:
    """The rows named by ``--rows``: None (all), ``networks``, ``classical`` (no weights), or
    comma-separated keys. Raises SmapkitError naming the known keys for an unknown one, and
    for a key given twice (each row runs once: a repeat would overwrite the first run)."""
    if not wanted:
        return list(specs)
    keys = {s.key for s in specs}
    chosen: set[str] = set()
    names = [w.strip() for w in wanted.split(",") if w.strip()]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        from smapkit.core.errors import SmapkitError
        raise SmapkitError(f"--rows: {', '.join(repeated)} given more than once; a table runs each row once "
                           "(for repeats run the command again with another --out and --work)")
    for name in names:
        if name == "networks":
            chosen |= {s.key for s in specs if s.network}
        elif name == "classical":
            chosen |= {s.key for s in specs if not s.network}
        elif name in keys:
            chosen.add(name)
        else:
            from smapkit.core.errors import SmapkitError
            raise SmapkitError(f"--rows: unknown row '{name}' (rows of this table: {', '.join(sorted(keys))}, "
                               "or networks / classical)")
    return [s for s in specs if s.key in chosen]


# ---------------------------------------------------------------- running one row

DEADLINE: list[float] = []   # time.monotonic() after which rows are not started (``--budget-s``)


NOT_TRAINED = "weights not trained"


def run_row(label: str, dataset: str, overrides: list[str], run_dir: Path, **extra) -> dict:
    """Run one configuration into ``run_dir``; a row with ``status`` ok, unavailable (only
    when a weights file does not exist: reason ``weights not trained: <the SmapkitError>``)
    or failed (any other error, a SmapkitError included: an unreadable or mismatched weights
    file, a bad override, a missing plugin; traceback in ``run_dir/error.txt``).
    ``extra`` (key, difficulty, seed, run, ...) is copied into the row."""
    from smapkit.mapping.config import compose_config
    from smapkit.core.errors import MissingWeightsError
    from smapkit.mapping.runner import run

    row = {"row": label, "dataset": dataset, **extra, "overrides": overrides, "run_dir": str(run_dir)}
    if DEADLINE and time.monotonic() > DEADLINE[0]:
        return row | {"status": "skipped", "reason": "not run: the --budget-s wall-clock budget was spent "
                                                     "(fill it with --rows)"}
    from smapkit.adapt import adapt, split_arguments

    run_overrides, adapt_options, _ = split_arguments(overrides)
    app = "smapkit.adapt" if adapt_options else "smapkit"    # adapt.* options: adapt, then map
    print(f"[tables] {dataset} / {label}: python -m {app} {' '.join(overrides)}", flush=True)
    try:
        cfg = compose_config(run_overrides)
        run_dir.mkdir(parents=True, exist_ok=True)
        _write_hydra_files(run_dir, cfg, run_overrides)
        metrics = adapt(run_overrides, adapt_options, run_dir) if adapt_options else run(cfg, run_dir)
    except MissingWeightsError as exc:   # only an absent file; a broken one is a failure below
        print(f"[tables]   unavailable: {exc}", flush=True)
        return row | {"status": "unavailable", "reason": f"{NOT_TRAINED}: {exc}"}
    except Exception as exc:  # reported as a row, with the traceback in the run folder
        return _failed(row, run_dir, exc)
    return row | {"status": "ok", "metrics": kept(metrics)}


def _failed(row: dict, run_dir: Path, exc: Exception) -> dict:
    """A "failed" row for ``exc``, its traceback in ``run_dir/error.txt``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "error.txt").write_text("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    print(f"[tables]   failed: {type(exc).__name__}: {exc}", flush=True)
    return row | {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}


def _write_hydra_files(run_dir: Path, cfg, overrides: list[str]) -> None:
    """``.hydra/overrides.yaml`` and ``config.yaml`` as the CLI writes them, so
    ``python -m smapkit.evaluate RUN_DIR`` and the ablation collector read these runs too."""
    from omegaconf import OmegaConf

    hydra_dir = run_dir / ".hydra"
    hydra_dir.mkdir(parents=True, exist_ok=True)
    (hydra_dir / "overrides.yaml").write_text(yaml.safe_dump(list(overrides)))
    OmegaConf.save(cfg, hydra_dir / "config.yaml")


def kept(metrics: dict) -> dict:
    """The ``metrics.json`` groups a table keeps (faults reduced to their counts)."""
    keep = ("dataset", "plugins", "frames", "keyframes", "mapped_keyframes", "depth", "depth_fused", "mesh",
            "trajectory", "timing_ms", "latency", "memory", "wall_s", "faults", "backlog", "playback",
            "keyframe_selection")
    out = {k: metrics[k] for k in keep if k in metrics}
    if isinstance(out.get("faults"), dict):
        out["faults"] = {"total": out["faults"].get("total", 0), "counts": out["faults"].get("counts", {})}
    return out


def merge_runs(previous: list[dict], new: list[dict], identity=("dataset", "row", "run")) -> list[dict]:
    """``previous`` with each row of ``new`` replacing the row of the same identity (or
    appended): a ``--rows`` re-run updates its rows in a committed report, keeps the rest.
    A row's ``key`` (its spec's, stable when a label is reworded) stands for its label."""
    def ident(r):
        return tuple(r.get("key") or r.get("row") if k == "row" else r.get(k) for k in identity)
    fresh = {ident(r): r for r in new}
    out = [fresh.pop(ident(r), r) for r in previous]
    return out + list(fresh.values())


def not_run_rows(rows: list[dict], specs: list[RowSpec], table_name: str,
                 runs_on=lambda dataset, spec: True) -> list[dict]:
    """Placeholder rows for each (dataset, spec) that ``rows`` lack (a ``--rows`` run into a
    report that does not have them yet): they say how to make them instead of disappearing.
    ``runs_on(dataset, spec)`` False: the table never runs that row there (no placeholder)."""
    out = []
    for ds in dict.fromkeys(r["dataset"] for r in rows):
        sample = next(r for r in rows if r["dataset"] == ds)
        have = {r.get("key") or r["row"] for r in rows if r["dataset"] == ds}
        context = {k: sample[k] for k in ("difficulty", "seed") if k in sample}
        out += [{"row": s.label, "key": s.key, "dataset": ds, **context, "run": 0 if "run" in sample else None,
                 "status": "not run", "overrides": s.overrides, "run_dir": "",
                 "reason": f"make it with `python benchmarks/tables.py {table_name} --rows {s.key}`"}
                for s in specs if s.key not in have and s.label not in have and runs_on(ds, s)]
    return out


def order_like(rows: list[dict], specs: list[RowSpec]) -> list[dict]:
    """``rows`` sorted by dataset (first appearance) then by the table's row order; a row whose
    ``key`` names a spec takes that spec's current label."""
    label = {s.key: s.label for s in specs}
    rows = [r | {"row": label[r["key"]]} if r.get("key") in label else r for r in rows]
    rank = {s.label: i for i, s in enumerate(specs)}
    datasets = list(dict.fromkeys(r["dataset"] for r in rows))
    return sorted(rows, key=lambda r: (datasets.index(r["dataset"]), rank.get(r["row"], len(rank)),
                                       r.get("run") or 0))


# ---------------------------------------------------------------- tables


def cells(row: dict, group: str, columns) -> list:
    if row["status"] != "ok":
        return [f"{row['status']}: {short(row['reason'])}"] + [None] * (len(columns) - 1)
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
                                [[r["row"], *cells(r, group, columns)] for r in sub])
        lines.append("")
    return lines


def short(reason, limit: int = 200) -> str:
    """A reason as a table cell: its first ``limit`` characters (the JSON keeps all of it)."""
    text = str(reason)
    return text if len(text) <= limit else text[:limit].rstrip() + " ..."


def slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")
