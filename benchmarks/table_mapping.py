"""The "Mapping system" table (the paper's Tables 3-5 protocol) for ``benchmarks/tables.py mapping``.

The full system (parallel threads, as a user runs it) on synthetic easy / medium / difficult
sequences of held-out seeds (``MAPPING_SEEDS``, fixed here, never used for training or tuning),
each configuration run ``runs`` times (``seed=0,1,2``: the run-to-run spread of the threaded
system) and averaged as the paper does: the mean over a sequence's runs, then over its seeds.
Rows: the paper's baseline (``gtsam_vio`` + ``mvs=simplerecon``, no completion) and ours
(``gtsam_vio`` + ``completer=spa`` + ``mvs=spa``), the monocular ``gtsam_vo`` rows (scored
after Sim3 alignment), and the classical system (plane sweep on the interpolated prior) that
needs no trained weights. Each row has a keyframe-depth line and a "fused" line (depth
rendered from the fused map), mesh metrics at 5 cm and the ATE. Depth is scored within 3 m
(the paper's EuRoC cap) unless ``--depth-cap`` says otherwise.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from bench_common import markdown_table, progress
from table_runs import DEPTH_COLUMNS, MESH_COLUMNS, RowSpec, order_like, run_row, short, slug

MAPPING_SEEDS = (1001, 1002)       # held out (scene and trajectory seed); trackers were tuned on seeds 0 and 1
DIFFICULTIES = ("easy", "medium", "difficult")
# 640x480: at 320x240 gtsam_vio lost its scale on the slow (easy) tuning sequences (seeds 0-1,
# 12 s: ATE 25-66 cm vs 0.9-2.4 cm at 640x480); the networks resample to their working size anyway
FULL = {"seeds": MAPPING_SEEDS, "difficulties": DIFFICULTIES, "runs": 3, "duration_s": 12.0,   # VIO starts after 4 s
        "width": 640, "height": 480}
QUICK = {"seeds": MAPPING_SEEDS[:1], "difficulties": ("medium",), "runs": 2, "duration_s": 3.0,
         "width": 160, "height": 120}   # network rows run once in quick mode

DEPTH, MESH = DEPTH_COLUMNS, MESH_COLUMNS
TRAJ = [("ATE (m)", "ate_rmse_m")]


def mapping_rows(quick: bool) -> list[RowSpec]:
    """The table's rows; quick: small network working sizes and few planes."""
    planes = ["mvs.width=160", "mvs.height=120", "mvs.num_planes=16"] if quick else []
    net = ["mvs.height=96"] if quick else []
    comp = ["completer.height=96"] if quick else []
    # quick sequences (3 s) are shorter than gtsam_vio's 4 s moving start: a 1 s one
    vio = ["tracker=gtsam_vio", "tracker.init_min_span_s=1", "tracker.init_keyframes=10"] if quick \
        else ["tracker=gtsam_vio"]
    return [RowSpec("vio_planesweep", "classical (gtsam_vio + interp + planesweep)",
                    [*vio, "completer=interp", "mvs=planesweep", *planes]),
            RowSpec("vo_planesweep", "classical mono (gtsam_vo + interp + planesweep, Sim3)",
                    ["tracker=gtsam_vo", "completer=interp", "mvs=planesweep", *planes]),
            RowSpec("baseline", "baseline (gtsam_vio + simplerecon)",
                    [*vio, "completer=none", "mvs=simplerecon", *net], network=True),
            RowSpec("ours", "ours (gtsam_vio + completer=spa + mvs=spa)",
                    [*vio, "completer=spa", "mvs=spa", *comp, *net], network=True),
            RowSpec("ours_checked", "ours, checked (gtsam_vio + completer=spa + mvs=spa_checked)",
                    [*vio, "completer=spa", "mvs=spa_checked", *comp, *net], network=True),
            RowSpec("ours_mono", "ours mono (gtsam_vo + completer=spa + mvs=spa, Sim3)",
                    ["tracker=gtsam_vo", "completer=spa", "mvs=spa", *comp, *net], network=True)]


def sequence_overrides(difficulty: str, seed: int, size: dict) -> list[str]:
    return ["dataset=synthetic", f"dataset.difficulty={difficulty}", f"dataset.scene_seed={seed}",
            f"dataset.trajectory_seed={seed}", f"dataset.duration_s={size['duration_s']:g}",
            f"dataset.width={size['width']}", f"dataset.height={size['height']}"]


def run_mapping(specs: list[RowSpec], size: dict, depth_cap: float | None, quick: bool, work: Path) -> list[dict]:
    """Every (difficulty, seed, row, run) of the table; one row dict per run."""
    cap = [f"evaluation.depth_max={depth_cap:g}"] if depth_cap else ["evaluation.depth_max=null"]
    quick_eval = ["evaluation.mesh_samples=20000"] if quick else []
    runs = []
    counts = [1 if (quick and spec.network) else int(size["runs"]) for spec in specs]   # quick: the network rows once
    shown = progress(len(size["difficulties"]) * len(size["seeds"]) * sum(counts), "mapping table")
    for difficulty in size["difficulties"]:
        for seed in size["seeds"]:
            dataset = f"{difficulty} seed {seed}"
            for spec, count in zip(specs, counts):
                for r in range(count):
                    overrides = [*sequence_overrides(difficulty, seed, size), "progress.enabled=false",
                                 f"seed={r}", *cap, *quick_eval, *spec.overrides]
                    run_dir = work / slug(dataset) / spec.key / f"run{r}"
                    row = run_row(spec.label, dataset, overrides, run_dir, key=spec.key, difficulty=difficulty,
                                  seed=seed, run=r)
                    runs.append(row)
                    shown.update()
                    if row["status"] == "unavailable":   # the same plugin/weights error on every run
                        runs += [row | {"run": k, "run_dir": str(work / slug(dataset) / spec.key / f"run{k}")}
                                 for k in range(r + 1, count)]
                        shown.update(count - r - 1)
                        break
    shown.close()
    return runs


# ---------------------------------------------------------------- averaging


def _mean_groups(dicts: list[dict]) -> dict:
    """Per group and metric, the mean over ``dicts`` (metric dicts of runs or seeds) that have it."""
    out: dict = {}
    for group in ("depth", "depth_fused", "mesh", "trajectory"):
        keys = [k for _, k in (DEPTH if group.startswith("depth") else MESH if group == "mesh" else TRAJ)]
        vals = {k: [d[group][k] for d in dicts if isinstance(d.get(group, {}).get(k), (int, float))] for k in keys}
        if any(vals.values()):
            out[group] = {k: (float(np.mean(v)) if v else None) for k, v in vals.items()}
    return out


def aggregate(runs: list[dict], specs: list[RowSpec]) -> list[dict]:
    """Per (row, difficulty) and per row over all difficulties ("average"): the mean of the
    ok runs of each seed, then the mean over the seeds; ``ok``/``total`` run counts; when no
    run is ok, the status and reason of the first run."""
    out = []
    difficulties = list(dict.fromkeys(r["difficulty"] for r in runs))
    labels = [s.label for s in specs if any(r["row"] == s.label for r in runs)]
    labels += [lab for lab in dict.fromkeys(r["row"] for r in runs) if lab not in labels]
    for label in labels:
        per_difficulty = []
        for difficulty in difficulties:
            mine = [r for r in runs if r["row"] == label and r["difficulty"] == difficulty]
            if not mine:
                continue
            ok = [r for r in mine if r["status"] == "ok"]
            seeds = list(dict.fromkeys(r["seed"] for r in ok))
            per_seed = [_mean_groups([r["metrics"] for r in ok if r["seed"] == s]) for s in seeds]
            entry = {"row": label, "key": mine[0].get("key"), "difficulty": difficulty, "ok": len(ok),
                     "total": len(mine), "seeds": seeds, "values": _mean_groups(per_seed) if ok else None,
                     "status": "ok" if ok else mine[0]["status"],
                     "reason": None if ok else mine[0].get("reason")}
            per_difficulty.append(entry)
            out.append(entry)
        good = [e for e in per_difficulty if e["values"]]
        if len(per_difficulty) > 1:
            out.append({"row": label, "key": per_difficulty[0]["key"], "difficulty": "average",
                        "ok": sum(e["ok"] for e in per_difficulty), "total": sum(e["total"] for e in per_difficulty),
                        "values": _mean_groups([e["values"] for e in good]) if len(good) == len(per_difficulty) else None,
                        "status": "ok" if len(good) == len(per_difficulty) else "incomplete",
                        "reason": None if len(good) == len(per_difficulty) else
                        "not every difficulty has an ok run: " + "; ".join(
                            f"{e['difficulty']}: {e['status']} {e['reason'] or ''}".strip() for e in per_difficulty
                            if not e["values"])})
    return out


# ---------------------------------------------------------------- report


def _line(label: str, entry: dict, group: str, columns) -> list:
    count = f"{entry['ok']}/{entry['total']}"
    if not entry["values"]:
        return [label, count, f"{entry['status']}: {short(entry['reason'])}"] + [None] * (len(columns) - 1)
    values = entry["values"].get(group)
    if not values:
        return [label, count, f"no {group} scores"] + [None] * (len(columns) - 1)
    return [label, count, *(values.get(k) for _, k in columns)]


def mapping_report(runs: list[dict], specs: list[RowSpec], settings: dict) -> tuple[dict, list[str]]:
    """The JSON tables and the Markdown body of the mapping table from its runs."""
    runs = order_like(runs, specs)
    agg = aggregate(runs, specs)
    blocks = list(dict.fromkeys(e["difficulty"] for e in agg))
    result = {"settings": settings, "aggregated": agg, "runs": runs,
              "tables": {"mapping_depth": {"columns": [c for c, _ in DEPTH], "groups": ["depth", "depth_fused"]},
                         "mapping_mesh": {"columns": [c for c, _ in MESH], "groups": ["mesh"]},
                         "mapping_trajectory": {"columns": [c for c, _ in TRAJ], "groups": ["trajectory"]}}}
    cap = settings.get("depth_cap_m")
    md = ["## Mapping system (Tables 3-5 protocol)", "",
          f"Synthetic sequences, held-out seeds {', '.join(map(str, settings['seeds']))}, difficulties "
          f"{', '.join(settings['difficulties'])}; {settings['duration_s']:g} s at {settings['width']}x{settings['height']} "
          f"RGB, IMU noise on; {settings['runs']} runs per configuration (`seed=0..{settings['runs'] - 1}`, parallel "
          "threads), averaged over the runs of each sequence, then over its seeds; `runs` counts the ok runs. "
          "Metric rows (gtsam_vio) are scored after SE3 alignment, monocular rows (gtsam_vo) after Sim3 (depth "
          "and mesh scaled by it). Depth " + (f"within {cap:g} m (the paper's EuRoC cap)." if cap else "uncapped."), ""]
    md += ["### Depth: keyframe depth and depth rendered from the fused map (fused)", ""]
    for b in blocks:
        lines = []
        for e in (e for e in agg if e["difficulty"] == b):
            lines += [_line(e["row"], e, "depth", DEPTH), _line(f"{e['row']} (fused)", e, "depth_fused", DEPTH)]
        md += [f"**{b}**", "", *markdown_table(["row", "runs", *(c for c, _ in DEPTH)], lines), ""]
    md += ["### Mesh (5 cm) and trajectory", ""]
    for b in blocks:
        lines = [_line(e["row"], e, "mesh", MESH)[:2 + len(MESH)] +
                 [(e["values"] or {}).get("trajectory", {}).get("ate_rmse_m")] for e in agg if e["difficulty"] == b]
        md += [f"**{b}**", "", *markdown_table(["row", "runs", *(c for c, _ in MESH), "ATE (m)"], lines), ""]
    md += pattern_notes(agg)
    failed = [r for r in runs if r["status"] == "failed"]
    if failed:
        md += ["### Failed runs", "", *(f"- {r['dataset']} / {r['row']} run {r['run']}: {r['reason']}" for r in failed), ""]
    return result, md


def pattern_notes(agg: list[dict]) -> list[str]:
    """The paper's pattern in words: ours ahead of the baseline, fused ahead of keyframe depth."""
    notes = []
    by = {(e["key"], e["difficulty"]): e for e in agg}

    def absrel(e, group):
        return ((e or {}).get("values") or {}).get(group, {}).get("abs_rel")
    for difficulty in dict.fromkeys(e["difficulty"] for e in agg):
        ours, base = by.get(("ours", difficulty)), by.get(("baseline", difficulty))
        a, b = absrel(ours, "depth"), absrel(base, "depth")
        if a is None or b is None:
            notes.append(f"- {difficulty}: ours vs baseline cannot be compared yet (ours: "
                         f"{(ours or {}).get('status', 'not run')}, baseline: {(base or {}).get('status', 'not run')}).")
        else:
            notes.append(f"- {difficulty}: ours AbsRel {a:.4f} vs baseline {b:.4f}: " +
                         ("ours ahead, as in the paper." if a < b else "ours NOT ahead (the paper's pattern fails)."))
        for e in (e for e in agg if e["difficulty"] == difficulty):
            k, f = absrel(e, "depth"), absrel(e, "depth_fused")
            if k is not None and f is not None:
                notes.append(f"- {difficulty} / {e['row']}: fused AbsRel {f:.4f} vs keyframe {k:.4f}: " +
                             ("fused ahead, as in the paper." if f < k else "fused NOT ahead (the paper's pattern fails)."))
    return ["### Against the paper's pattern", "", *notes, ""] if notes else []
