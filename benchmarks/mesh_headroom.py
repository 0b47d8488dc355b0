"""How precise must keyframe depth be for a good mesh, and can a filter stand in for precision?

    python benchmarks/mesh_headroom.py                 # makes the runs below, then scores them
    python benchmarks/mesh_headroom.py RUN_DIR [...]   # any finished runs with ground-truth depth

Without run folders it runs ``python -m smapkit tracker=groundtruth mvs=spa`` (the network alone
on the default synthetic room, with its ground-truth poses) and, when
``../shared/data/hololens_office`` exists, the same on the real HoloLens walk with its recorded
poses. Each run's keyframe depth is fused again by the run's own
fuser after one of these per-pixel masks, and the mesh is scored as the run was:

- ``all``: every predicted pixel (the run itself, re-fused);
- ``oracle rel < t``: only pixels within ``t`` of the ground-truth depth, the best any filter of
  this depth could do at that share of pixels (it uses the ground truth, so no method can);
- ``consistent rel r, n >= k``: pixels whose back-projection lands, in at least ``k`` of the
  nearby keyframes (``NEIGHBOURS`` either side), within ``r`` of that keyframe's own predicted
  depth: the multi-view geometric check of MVS fusion pipelines (no ground truth).

Writes ``benchmarks/results/mesh_headroom.json`` and ``.md``.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench_common import ROOT, RESULTS, header, header_markdown, markdown_table, track, write_results
from smapkit.evaluation.depth import resize_nearest
from smapkit.core.geometry import backproject, invert_pose, project, transform_points
from smapkit.core.types import PinholeCamera

NEIGHBOURS = 5
ORACLE = (0.02, 0.05)
CONSISTENT = ((0.01, 3), (0.02, 2), (0.03, 2))
HOLOLENS = ROOT.parent / "shared" / "data" / "hololens_office"


def neighbour_disagreement(depths: list[np.ndarray], world_T_cams: list[np.ndarray], camera: PinholeCamera,
                           i: int, neighbours: int = NEIGHBOURS) -> np.ndarray:
    """(M, H, W) for the M keyframes within ``neighbours`` of ``i``: how far (relative) keyframe
    ``i``'s back-projected pixel lands from that keyframe's own depth there; inf where it falls
    behind the camera, outside the image or on no depth. ``depths`` HxW metres (0 = none),
    ``world_T_cams`` 4x4 camera-to-world, ``camera`` at the depth maps' size."""
    h, w = depths[i].shape
    d = depths[i].ravel()
    points = transform_points(world_T_cams[i], backproject(depths[i], camera))
    out = []
    for j in range(max(0, i - neighbours), min(len(depths), i + neighbours + 1)):
        if j == i:
            continue
        uv, z = project(transform_points(invert_pose(world_T_cams[j]), points), camera)
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        ok = (d > 0) & (z > 1e-3) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        seen = np.zeros(h * w)
        seen[ok] = depths[j][vi[ok], ui[ok]]
        ok &= seen > 0
        out.append(np.where(ok, np.abs(seen - z) / np.where(ok, z, 1.0), np.inf).reshape(h, w))
    return np.stack(out)


def masks_of(depths, rel_errors, world_T_cams, camera) -> dict[str, list[np.ndarray]]:
    """Mask name -> one HxW bool mask per keyframe (see the module docstring); ``rel_errors``
    HxW relative errors against the ground truth (inf where it has none)."""
    valid = [d > 0 for d in depths]
    out = {"all": valid}
    for t in ORACLE:
        out[f"oracle rel < {t:g}"] = [m & (e < t) for m, e in zip(valid, rel_errors)]
    disagreement = [neighbour_disagreement(depths, world_T_cams, camera, i) for i in range(len(depths))]
    for r, k in CONSISTENT:
        out[f"consistent rel {r:g}, n >= {k}"] = [m & ((dis < r).sum(0) >= k) for m, dis in zip(valid, disagreement)]
    return out


def score_masks(run_dir: Path, label: str) -> list[dict]:
    """Re-fuse ``run_dir``'s keyframes under every mask; one row per mask."""
    from omegaconf import OmegaConf

    from smapkit.mapping.config import compose_config
    from smapkit.io.depth import read_keyframes
    from smapkit.mapping.runner import build_dataset, build_stage, score

    cfg = compose_config(list(OmegaConf.load(run_dir / ".hydra" / "overrides.yaml")))
    dataset = build_dataset(cfg)
    records = {r.timestamp_ns: r for r in read_keyframes(run_dir / "keyframes")}
    frames = [f for f in dataset if f.timestamp_ns in records and f.gt_depth is not None]
    if len(frames) < 2:
        raise SystemExit(f"{run_dir}: fewer than 2 keyframes with ground-truth depth; nothing to measure")
    recs = [records[f.timestamp_ns] for f in frames]
    h, w = recs[0].depth.shape
    depths = [r.depth.astype(np.float32) for r in recs]
    gts = [resize_nearest(f.gt_depth, h, w) for f in frames]
    rel_errors = [np.where(g > 0, np.abs(d - g) / np.maximum(g, 1e-6), np.inf) for d, g in zip(depths, gts)]
    views = [(f.timestamp_ns, r.camera, f.gt_world_T_cam, f.gt_depth) for f, r in zip(frames, recs)]
    rows = []
    masks_by_name = masks_of(depths, rel_errors, [r.world_T_cam for r in recs], recs[0].camera.scaled(w, h))
    for name, masks in track(masks_by_name.items(), f"re-fusing {label}", "mask"):
        _, fuser = build_stage(cfg, "fuser")
        for f, r, d, m in zip(frames, recs, depths, masks):
            fuser.integrate(np.where(m, d, 0).astype(np.float32), f.image, r.camera, r.world_T_cam)
        mesh = score(cfg, dataset, views, None, [], fuser.extract_mesh())["mesh"]
        kept = np.concatenate([m.ravel() for m in masks])
        err = np.concatenate([e[m & np.isfinite(e)] for e, m in zip(rel_errors, masks)])
        rows.append({"run": label, "mask": name, "kept": float(kept.mean()),
                     "median_rel_error": float(np.median(err)) if err.size else None,
                     "precision": mesh["precision"], "recall": mesh["recall"], "fscore": mesh["fscore"]})
        print(rows[-1], flush=True)
    return rows


def make_runs(work: Path) -> list[tuple[str, Path]]:
    """The default runs: (label, run folder)."""
    runs = [("synthetic default room (ground-truth poses), mvs=spa", work / "synthetic_spa",
             ["tracker=groundtruth", "mvs=spa"])]
    if HOLOLENS.is_dir():
        runs.append(("real HoloLens walk (recorded poses), mvs=spa", work / "hololens_spa",
                     ["mvs=spa", "dataset=folder", f"dataset.path={HOLOLENS}", "tracker=groundtruth"]))
    for _, out, overrides in track(runs, "mesh headroom runs"):
        if not (out / "metrics.json").is_file():
            subprocess.run([sys.executable, "-m", "smapkit", *overrides, "progress.enabled=false",
                            f"hydra.run.dir={out}"], cwd=ROOT, check=True)
    return [(label, out) for label, out, _ in runs]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", type=Path, help="finished smapkit run folders (default: make them)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/smapkit_mesh_headroom"), help="where made runs go")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    meta = header()
    labelled = [(str(p), p) for p in args.runs] if args.runs else make_runs(args.work)
    rows = []
    for label, run_dir in labelled:
        rows += score_masks(run_dir, label)
    md = ["# Mesh headroom: depth precision against mesh F-score", "", *header_markdown(meta), "",
          "\n\n".join(__doc__.split("\n\n")[2:4]).strip(), "",
          "Mesh at the run's threshold (5 cm) against the run's reference surface; `kept` is the share of "
          "the keyframes' pixels fused, `median rel error` that of the kept pixels against the ground truth. "
          "Fusing the same depth again moves the mesh metrics by up to about 0.002 (three runs of the "
          "script: Open3D's integration is not bit-reproducible); the masks themselves are.", ""]
    for label, _ in labelled:
        md += [f"**{label}**", ""]
        md += markdown_table(["mask", "kept", "median rel error", "Prec", "Recall", "F-score"],
                             [[r["mask"], r["kept"], r["median_rel_error"], r["precision"], r["recall"], r["fscore"]]
                              for r in rows if r["run"] == label]) + [""]
    write_results(args.out, "mesh_headroom", {**meta, "rows": rows}, "\n".join(md))


if __name__ == "__main__":
    main()
