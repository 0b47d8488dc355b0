"""How close are the training's simulated sparse points to the tracker's landmarks?

    python benchmarks/sparse_realism.py --sequences 1e,1m,2e,4m

The completer and SPA-MVSNet take the reference keyframe's sparse depth. At run time
``tracker=gtsam_vio`` makes it from its landmarks; in training (and with ``tracker=groundtruth``)
``smapkit.training.simulation`` draws it with a noise model. This script measures both on the
same frames of the VIO's tuning sequences (never the held-out seeds):

- ``gtsam_vio``: one run of the shipped default's tracker per sequence (``completer=interp
  mvs=prior``, the cheapest depth: the sparse points do not depend on it), the sparse depth of
  every keyframe the depth stage selects, against the keyframe's ground-truth depth;
- each noise model of ``NOISE_ROWS`` (the paper's defaults, ``conf/sparse/vio_like.yaml``): the
  simulation on every 10th frame of the same sequence at the training size 256x192.

Per sequence: points per keyframe (median), median depth error (metres and as a fraction of
the depth), the share within 5 cm and the share more than 0.3 m off.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench_common import RESULTS, ROOT, add_report_options, markdown_table, progress, report_markdown, report_meta, \
    rewrite_report, write_results
from vio_mapping import sequence_overrides

TRAIN_SIZE = (256, 192)
FRAME_STRIDE = 10


def noise_rows() -> dict[str, dict]:
    """``{row: SparseNoise settings}``: the paper's defaults and the presets in ``conf/sparse/``."""
    from omegaconf import OmegaConf
    rows = {"paper noise (defaults)": {}}
    for path in sorted((ROOT / "conf" / "sparse").glob("*.yaml")):
        rows[f"+sparse={path.stem}"] = dict(OmegaConf.to_container(OmegaConf.load(path)))
    return rows


def point_stats(pairs: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    """Statistics of sparse depth maps against ground truth: ``pairs`` of (HxW sparse, 0 where
    none; HxW ground truth, 0 where unknown) of one size each."""
    counts, errors, relative = [], [], []
    for sparse, truth in pairs:
        both = (sparse > 0) & (truth > 0)
        counts.append(int((sparse > 0).sum()))
        e = np.abs(sparse[both] - truth[both]).astype(np.float64)
        errors.append(e)
        relative.append(e / truth[both])
    err, rel = np.concatenate(errors), np.concatenate(relative)
    if err.size == 0:
        return {"views": len(pairs), "points": 0}
    return {"views": len(pairs), "points": float(np.median(counts)), "median_error_m": round(float(np.median(err)), 4),
            "median_rel_error": round(float(np.median(rel)), 4), "within_5cm": round(float((err < 0.05).mean()), 3),
            "over_30cm": round(float((err > 0.3).mean()), 3)}


def tracker_points(name: str, work: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The sparse depth of every keyframe the depth stage selected in one gtsam_vio run, with
    its ground truth. Reads them where the pipeline makes them (``StageSteps._select``)."""
    import smapkit.mapping.steps as steps
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import run

    seen: list[tuple[np.ndarray, np.ndarray]] = []
    select = steps.StageSteps._select

    def recording(self, item):
        chosen = select(self, item)
        if chosen is not None and getattr(chosen, "gt_depth", None) is not None:
            seen.append((np.array(chosen.sparse, np.float32), np.array(chosen.gt_depth, np.float32)))
        return chosen

    steps.StageSteps._select = recording
    try:
        cfg = compose_config([*sequence_overrides(name), "completer=interp", "mvs=prior", "progress.enabled=false"])
        run(cfg, work / name)
    finally:
        steps.StageSteps._select = select
    return seen


def simulated_points(name: str, settings: dict, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """The simulation with ``settings`` on every ``FRAME_STRIDE``-th frame of the sequence, at
    the training size."""
    import cv2

    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_dataset
    from smapkit.training.simulation import SparseNoise, simulate_sparse_depth

    noise, rng = SparseNoise(**settings), np.random.default_rng(seed)
    w, h = TRAIN_SIZE
    out = []
    for i, frame in enumerate(build_dataset(compose_config(sequence_overrides(name)))):
        if i % FRAME_STRIDE or frame.gt_depth is None:
            continue
        image = cv2.resize(frame.image, (w, h), interpolation=cv2.INTER_AREA)
        truth = cv2.resize(frame.gt_depth, (w, h), interpolation=cv2.INTER_NEAREST)
        out.append((simulate_sparse_depth(image, truth, frame.camera.scaled(w, h), noise, rng), truth))
    return out


COLUMNS = ["source", "sequence", "views", "points", "median_error_m", "median_rel_error", "within_5cm", "over_30cm"]


def render(result: dict) -> str:
    rows = result["rows"]
    means = []
    for source in dict.fromkeys(r["source"] for r in rows):
        mine = [r for r in rows if r["source"] == source and r.get("points")]
        means.append({"source": f"**{source}**", "sequence": "mean", "views": sum(r["views"] for r in mine),
                      **{c: round(float(np.mean([r[c] for r in mine])), 4) for c in COLUMNS[3:]}})
    table = markdown_table(COLUMNS, [[r.get(c) for c in COLUMNS] for r in rows + means])
    how = (f"Sequences {', '.join(result['sequences'])} (the VIO's tuning sequences). `gtsam_vio`: `python -m smapkit "
           f"completer=interp mvs=prior dataset.scene_seed=S dataset.trajectory_seed=S dataset.difficulty=D`, every "
           f"keyframe the depth stage selected, at the camera's size; the noise rows: the simulation on every "
           f"{FRAME_STRIDE}th frame at {TRAIN_SIZE[0]}x{TRAIN_SIZE[1]} (the training size). Errors are of the points "
           f"with a ground-truth depth at their pixel.")
    return report_markdown("Sparse points: the tracker's landmarks against the training's simulation", result, how,
                           table, result.get("note", ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", default="1e,1m,2e,4m", help="seed + e / m / d (tuning: 1e,1m,2e,2m,...)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/smapkit_sparse_realism"))
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--name", default="sparse_realism")
    add_report_options(ap, "sparse_realism")
    a = ap.parse_args(argv)
    if a.summarise:
        rewrite_report(a.summarise, a.out, a.name, a.note, render)
        return 0
    names = [s for s in a.sequences.split(",") if s]
    models = noise_rows()
    rows = []
    with progress(len(names), "sequences", unit="sequence") as shown:
        for name in names:
            rows.append({"source": "gtsam_vio", "sequence": name, **point_stats(tracker_points(name, a.work))})
            for source, settings in models.items():
                rows.append({"source": source, "sequence": name, **point_stats(simulated_points(name, settings))})
            shown.update()
    rows.sort(key=lambda r: list(dict.fromkeys(["gtsam_vio", *models])).index(r["source"]))
    result = {**report_meta(a.note), "sequences": names, "rows": rows, "note": a.note}
    write_results(a.out, a.name, result, render(result))
    print(f"wrote {a.out / a.name}.json/.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
