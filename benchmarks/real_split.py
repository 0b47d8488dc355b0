"""Real frames as a training lever, split by time: fine-tune SPA-MVSNet on the first frames of
the shared HoloLens walk and score every row on the later frames only, which no row trained on.

``python benchmarks/real_split.py [--train-frames 90] [--steps 300]`` (about 40 minutes on a
2-core CPU), writing ``benchmarks/results/real_split.{json,md}``:

1. ``python -m smapkit.train`` from the shipped ``weights/spa.pt`` on the tuples of frames
   ``[0, train_frames)`` (``+data.train_loader.max_frames``; sensor depth as the target,
   sparse points simulated as always): stage 2 (completion frozen) and stage 3 (both
   networks), the same fixed recipe for both (lr 5e-5, 20 warm-up steps, batch 4, 3 sources,
   no validation: the final weights are scored, nothing is chosen);
2. the MVS table's protocol on frames ``[train_frames, end)`` (``dataset.start``):
   ground-truth poses, simulated sparse points, ``completer=spa``; rows ``planesweep``,
   ``spa`` and ``spa_checked`` with the shipped weights, then ``spa`` with each fine-tuned file.

``--levers self`` (``benchmarks/results/real_split_self.{json,md}``) teaches without the
sensor's depth instead (issue 24, lever 4): ``python -m smapkit.adapt`` on frames
``[0, train_frames)`` (``dataset.max_frames``; the tracker's poses and sparse points, no dense
depth), once with the photometric and sparse terms alone and once adding pseudo-labels from the
photometric check's confirmed pixels (``adapt.w_pseudo=1``; ``mvs=spa_checked``'s check, so
the classical sweep teaches where it is sure); each adapted file is then scored as above,
with ``mvs=spa`` (the network alone) and with ``mvs=spa_checked`` (the default's depth).

``--quick`` is the test mode (a few steps and frames; its numbers mean nothing).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bench_common import RESULTS, ROOT, header, header_markdown, markdown_table, track, write_results
from table_runs import run_row

DATA = ROOT.parent / "shared" / "data" / "hololens_office"
COLUMNS = (("depth", "abs_diff", "AbsDiff"), ("depth", "abs_rel", "AbsRel"), ("depth", "delta_1.25", "δ<1.25"),
           ("depth", "valid_pred_fraction", "predicted"), ("mesh", "precision", "Prec"),
           ("mesh", "recall", "Recall"), ("mesh", "fscore", "F-score"))
STAGES = (("stage 2", "spa"), ("stage 3", "spa_joint"))
SELF_TAUGHT = (("photometric + sparse points", []), ("+ the check's pseudo-labels", ["adapt.w_pseudo=1.0"]))


def fine_tune(model: str, data: Path, train_frames: int, steps: int, out: Path) -> Path:
    """Train ``+model=MODEL`` from the shipped file on the first frames; returns weights.pt."""
    from smapkit.train import main as train_main

    shipped = ROOT / "weights" / "spa.pt"
    overrides = [f"+model={model}", f"model.completion_weights={shipped}", f"train.init={shipped}",
                 "data.dataset=folder", f"data.train={data}", f"+data.train_loader.max_frames={train_frames}",
                 "data.val=", "data.train_sources=3", f"train.steps={steps}", "train.lr=5e-5",
                 f"train.warmup_steps={min(20, steps)}", "train.batch_size=4", f"train.val_every={steps}",
                 "train.checkpoint_every=50", "train.bn_recalibration_batches=0", f"train.out_dir={out}",
                 f"hydra.run.dir={out / 'hydra'}", "train.resume=false"]
    print(f"[real_split] python -m smapkit.train {' '.join(overrides)}", flush=True)
    if train_main(overrides) != 0:
        raise SystemExit(f"real_split: training {model} failed")
    return out / "weights.pt"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, default=DATA, help="a dataset=folder recording with depth")
    p.add_argument("--train-frames", type=int, default=90, help="frames [0, N) train, [N, end) are scored")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--work", type=Path, default=Path("/tmp/smapkit_real_split"))
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--levers", choices=("supervised", "self"), default="supervised",
                   help="supervised: smapkit.train on sensor depth; self: smapkit.adapt without it")
    p.add_argument("--name", default="", help="results name (default real_split[_self][_quick])")
    p.add_argument("--quick", action="store_true", help="test mode: 2 steps, 12 scored frames")
    a = p.parse_args(argv)
    if not (a.data / "images").is_dir():
        print(f"real_split: {a.data} is not a dataset=folder recording (no images/)", file=sys.stderr)
        return 2
    steps = 2 if a.quick else a.steps
    meta = header()
    t0 = time.perf_counter()
    common = ["dataset=folder", f"dataset.path={a.data}", "tracker=groundtruth", "pipeline.parallel=false",
              "progress.enabled=false", "completer=spa"]
    adapted = []
    if a.levers == "supervised":
        files = {name: fine_tune(model, a.data, a.train_frames, steps, a.work / model) for name, model in STAGES}
    else:
        files = {}
        for i, (name, extra) in enumerate(SELF_TAUGHT):
            out = a.work / f"adapt{i}"
            adapted.append(run_row(f"adapting on frames 0-{a.train_frames - 1}: {name}", a.data.name,
                                   [*common, f"dataset.max_frames={12 if a.quick else a.train_frames}",
                                    "mvs=spa_checked",
                                    f"adapt.steps={steps}", *extra], out))
            files[f"adapted ({name})"] = out / "adapted.pt"
    base = [*common, f"dataset.start={a.train_frames}"]
    if a.quick:
        base.append("dataset.max_frames=12")
    shipped = [("planesweep", ["mvs=planesweep"]), ("spa (shipped)", ["mvs=spa"]),
               ("spa + photometric check (shipped, mvs=spa_checked)", ["mvs=spa_checked"])]
    # quick: the supervised quick run covers the shipped rows, the self-taught one skips them (a lean CI)
    rows_spec = [] if a.quick and a.levers == "self" else shipped
    verb = "fine-tuned" if a.levers == "supervised" else "self-taught"
    rows_spec += [(f"spa {verb} on frames 0-{a.train_frames - 1}, {name}",
                   ["mvs=spa", f"mvs.weights={path}", f"completer.weights={path}"]) for name, path in files.items()]
    if a.levers == "self":   # the default's depth (the network and its check) with the self-taught files
        rows_spec += [(f"spa + photometric check (mvs=spa_checked) {verb} on frames 0-{a.train_frames - 1}, {name}",
                       ["mvs=spa_checked", f"mvs.weights={path}", f"completer.weights={path}"])
                      for name, path in files.items()]
    rows = [run_row(label, a.data.name, base + extra, a.work / f"row{i}")
            for i, (label, extra) in enumerate(track(rows_spec, "real split rows"))]
    result = {**meta, "quick": a.quick, "levers": a.levers, "train_frames": a.train_frames, "steps": steps,
              "scored_frames": f"{a.train_frames}..end", "adaptation_runs": adapted, "rows": rows,
              "wall_s": round(time.perf_counter() - t0, 1)}
    table = [[r["row"]] + [r.get("metrics", {}).get(g, {}).get(k) for g, k, _ in COLUMNS] for r in rows]
    how = (f"Fine-tuned on the tuples of frames 0-{a.train_frames - 1} of `{a.data.name}` ({steps} steps "
           "from `weights/spa.pt`, lr 5e-5, batch 4, 3 sources; final weights, nothing chosen)."
           if a.levers == "supervised" else
           f"Self-taught with `python -m smapkit.adapt` on frames 0-{a.train_frames - 1} of `{a.data.name}` "
           f"({steps} steps from `weights/spa.pt`, the adaptation defaults otherwise; no dense depth: the "
           "photometric and sparse-point terms, then with `adapt.w_pseudo=1` the pseudo-labels of "
           "`mvs=spa_checked`'s photometric check; final weights, nothing chosen).")
    lines = ["# Real frames as a training lever, split by time", "", *header_markdown(meta), "",
             how + " Every row "
             f"is scored on frames {a.train_frames}-end only (`dataset.start={a.train_frames}`): the MVS "
             "table's protocol (ground-truth poses, simulated sparse points, `completer=spa`); mesh at 5 cm "
             "against a 1 cm fusion of those frames' sensor depth.", "",
             *markdown_table(["row"] + [c for _, _, c in COLUMNS], table)]
    name = a.name or "real_split" + ("_self" if a.levers == "self" else "") + ("_quick" if a.quick else "")
    write_results(a.out, name, result, "\n".join(lines))
    print(f"[real_split] wrote {a.out / (name + '.md')}")
    return 0 if all(r["status"] == "ok" for r in rows + adapted) else 1


if __name__ == "__main__":
    raise SystemExit(main())
