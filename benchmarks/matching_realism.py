"""Matching realism: how hard a fixed matcher finds the synthetic world's frames vs real ones.

Runs ``mvs=planesweep`` with its default settings (ground-truth poses, ``tracker=groundtruth``,
sequential mode) on held-out synthetic sequences (seeds in ``SYNTHETIC_SEEDS``, never used for
training or tuning; each world variant below) and on the real frames in ``../shared/data``
that have depth (the HoloLens walk), and reports the per-keyframe error distribution side by
side (median and quartiles of AbsRel and AbsDiff, share of GT pixels predicted). The world's
variants are the realism switches a sequence offers (``dataset.motion_blur``,
``dataset.difficulty``) and the pose error of a real tracker (``tracker.pose_sigma_t``,
``tracker.pose_sigma_deg``: the matcher sees a noisy pose, the scoring stays exact); a variant
closes the gap when its AbsRel moves into the real range.
Target (the realism issue): synthetic AbsRel at least the real frames' (measured side by side;
the issue's figure for the whole shared HoloLens walk is a mean of 0.078).

    python benchmarks/matching_realism.py [--quick] [--out DIR]

Writes ``matching_realism[_quick].{json,md}``.
"""
from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
from bench_common import RESULTS, ROOT, header, header_markdown, markdown_table, track, write_results

SYNTHETIC_SEEDS = (1101, 1102)          # held out: scene and trajectory seed
VARIANTS = {"default": [], "motion blur": ["dataset.motion_blur=true"],
            "medium motion": ["dataset.difficulty=medium"],
            # a real tracker's pose error (sigmas chosen on tuning seed 500, not on SYNTHETIC_SEEDS)
            "pose error 5 mm, 0.1 deg": ["tracker.pose_sigma_t=0.005", "tracker.pose_sigma_deg=0.1"]}
REAL = {"hololens_office": ROOT.parent / "shared" / "data" / "hololens_office"}
COMMON = ["tracker=groundtruth", "completer=none", "mvs=planesweep", "pipeline.parallel=false",
          "progress.enabled=false", "evaluation.enabled=false"]
TARGET_ABS_REL = 0.078


class KeyframeScores:
    """Observer: the MVS depth of every mapped keyframe, by timestamp (observers, like the
    stages, see no ground truth; :meth:`rows` scores them against the dataset's)."""

    def __init__(self) -> None:
        self.depth_by_ts: dict[int, np.ndarray] = {}

    def on_tracked(self, result) -> None:
        pass

    def on_mesh(self, mesh) -> None:
        pass

    def on_depth(self, keyframe, prediction) -> None:
        self.depth_by_ts[int(keyframe.timestamp_ns)] = prediction.depth

    def rows(self, dataset) -> list[dict]:
        """Depth errors of the keyframes against ``dataset``'s ground-truth depth, in keyframe order."""
        from smapkit.evaluation.depth import depth_metrics

        gt = {int(f.timestamp_ns): f.gt_depth for f in dataset if int(f.timestamp_ns) in self.depth_by_ts}
        return [depth_metrics(depth, gt[ts]) for ts, depth in self.depth_by_ts.items()
                if gt.get(ts) is not None and (gt[ts] > 0).any()]


def run_case(overrides: list[str], work: Path) -> dict:
    """Per-keyframe scores of one configuration, summarised."""
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_dataset, run

    cfg = compose_config([*COMMON, *overrides])
    scores = KeyframeScores()
    run(cfg, work, observers=[scores])
    return summarise(scores.rows(build_dataset(cfg)))


def summarise(rows: list[dict]) -> dict:
    """Median and quartiles over keyframes; ``keyframes`` counts them."""
    out: dict = {"keyframes": len(rows)}
    for key in ("abs_rel", "abs_diff", "valid_pred_fraction"):
        values = np.array([r[key] for r in rows if key in r and np.isfinite(r[key])], float)
        if len(values):
            q25, q50, q75 = np.percentile(values, [25, 50, 75])
            out[key] = {"median": round(float(q50), 4), "q25": round(float(q25), 4), "q75": round(float(q75), 4),
                        "mean": round(float(values.mean()), 4)}
    return out


def cases(quick: bool) -> list[tuple[str, str, list[str]]]:
    """``(data, variant, overrides)``: synthetic variants per seed, then the real frames."""
    size = ["dataset.width=256", "dataset.height=192", "dataset.duration_s=3"] if quick else ["dataset.duration_s=8"]
    seeds = SYNTHETIC_SEEDS[:1] if quick else SYNTHETIC_SEEDS
    variants = dict(list(VARIANTS.items())[:1]) if quick else VARIANTS
    out = [(f"synthetic seed {s}", name, ["dataset=synthetic", f"dataset.scene_seed={s}",
                                          f"dataset.trajectory_seed={s}", *size, *extra])
           for s in seeds for name, extra in variants.items()]
    for name, path in REAL.items():
        if path.is_dir():
            out.append((name, "real", ["dataset=folder", f"dataset.path={path}",
                                       *(["dataset.max_frames=30"] if quick else [])]))
        else:
            print(f"skipping {name}: {path} is absent (the shared data folder)")
    return out


def report(results: list[dict], meta: dict) -> str:
    cols = ["data", "variant", "keyframes", "AbsRel median [q25, q75]", "AbsDiff median m", "predicted"]
    rows = []
    for r in results:
        s = r["scores"]
        rel = s.get("abs_rel", {})
        rows.append([r["data"], r["variant"], s["keyframes"],
                     f"{rel.get('median', float('nan')):.3f} [{rel.get('q25', float('nan')):.3f}, "
                     f"{rel.get('q75', float('nan')):.3f}]",
                     f"{s.get('abs_diff', {}).get('median', float('nan')):.3f}",
                     f"{s.get('valid_pred_fraction', {}).get('median', float('nan')):.2f}"])
    lines = ["# Matching realism: plane sweep on synthetic vs real frames", "", *header_markdown(meta), "",
             *markdown_table(cols, rows), ""]
    synth = [r for r in results if r["variant"] != "real" and "abs_rel" in r["scores"]]
    real = [r["scores"]["abs_rel"]["median"] for r in results if r["variant"] == "real" and "abs_rel" in r["scores"]]
    real_med = float(np.median(real)) if real else float("nan")
    lines.append(f"Real frames: median AbsRel {real_med:.3f} in this run (the issue measured a mean of "
                 f"{TARGET_ABS_REL} over the whole shared HoloLens walk).")
    for variant in dict.fromkeys(r["variant"] for r in synth):
        med = float(np.median([r["scores"]["abs_rel"]["median"] for r in synth if r["variant"] == variant]))
        ratio = med / real_med if real else float("nan")
        verdict = "as hard as the real frames" if ratio >= 1 else "easier than the real frames"
        lines.append(f"- {variant}: synthetic median AbsRel {med:.3f}, {ratio:.2f} x the real frames': {verdict}.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed, one variant, short sequences")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    command = "python benchmarks/matching_realism.py" + (" --quick" if args.quick else "")
    meta = header(command)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (data, variant, overrides) in enumerate(track(cases(args.quick), "matching realism", "case")):
            print(f"[matching_realism] {data} / {variant}", flush=True)
            scores = run_case(overrides, Path(tmp) / str(i))
            results.append({"data": data, "variant": variant, "overrides": overrides, "scores": scores})
    name = "matching_realism_quick" if args.quick else "matching_realism"
    write_results(args.out, name, {**meta, "settings": COMMON, "target_abs_rel": TARGET_ABS_REL,
                                   "results": results}, report(results, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
