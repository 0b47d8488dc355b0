"""Train the ablation presets at one equal, reduced budget from the same starting network.

    python -m smapkit.world.training --out ~/ablation_train --scenes 40 --frames-per-scene 80 --seed 2
    python benchmarks/ablation_weights.py --train ~/ablation_train --work ~/ablation_runs [--steps 100]

Every row of the ablation table's architecture block (``benchmarks/table_ablation.py``) then
has weights made the same way: each preset of ``conf/model/`` (and ``simplerecon`` and ``spa``
themselves, the reference rows ``mvs=simplerecon_ablation`` and ``mvs=spa_ablation``) starts
from ``weights/simplerecon.pt`` (plain cost volume, no completion features) with
``train.init_partial=true``, which widens the layers that also read the completion features
with zeros on their new input channels (every SPA preset still has to learn its prior-residual
output, which SimpleRecon lacks: weights/ablations/README.md); the completion network of
``weights/spa.pt`` is frozen. Each then trains
``--steps`` steps of batch 4 (3 sources, 256x192, AdamW, cosine from ``--lr``) on the same
export with the same seed, so every preset sees the same samples in the same order. The final
weights are kept: nothing is chosen on validation data. A preset costs about ``--steps`` x 3 s
on one quiet core.

Outputs: ``weights/ablations/<preset>.pt`` (the MVS module alone in half precision, about
4 MB; the plugins load it as float32) and ``benchmarks/results/ablation_weights.{json,md}``
(per preset: its budget, logged seconds, the last training losses, what the warm start
loaded). A preset whose file already has this budget is skipped; an interrupted one resumes
from its checkpoint in ``--work``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch
from bench_common import RESULTS, ROOT, markdown_table, report_markdown, report_meta, write_results
from table_ablation import ARCHITECTURE_PRESETS, BEYOND_PAPER_PRESETS

PRESETS = ("simplerecon", "spa", *ARCHITECTURE_PRESETS, *BEYOND_PAPER_PRESETS)
WEIGHTS = ROOT / "weights"


def budget(a) -> dict:
    """What makes two presets' training equal (recorded in each file's meta)."""
    return {"init": "simplerecon.pt", "completion": "spa.pt", "steps": a.steps, "batch_size": 4, "train_sources": 3,
            "lr": a.lr, "warmup_steps": 10, "seed": 0, "train": str(Path(a.train).expanduser())}


def train_command(preset: str, a, out: Path) -> list[str]:
    """The ``smapkit.train`` command of one preset: :func:`budget`'s settings, only the model differs."""
    bud = budget(a)
    model = [f"+model={preset}"] + ([] if preset == "simplerecon" else
                                    [f"model.completion_weights={WEIGHTS / bud['completion']}"])
    return [sys.executable, "-m", "smapkit.train", *model, f"train.init={WEIGHTS / bud['init']}",
            "train.init_partial=true", f"data.train={bud['train']}", "data.val=", f"data.train_sources={bud['train_sources']}",
            f"train.steps={bud['steps']}", f"train.lr={bud['lr']}", f"train.warmup_steps={bud['warmup_steps']}",
            f"train.batch_size={bud['batch_size']}", f"train.threads={a.threads}", f"train.seed={bud['seed']}",
            "train.checkpoint_every=25", "train.log_every=10", "train.bn_recalibration_batches=0",
            f"train.out_dir={out}", f"hydra.run.dir={out}", "progress.enabled=false"]


def half_precision_mvs(src: Path, dst: Path, meta: dict) -> None:
    """The ``mvs`` module of a training export, floating tensors as float16, into ``dst``."""
    blob = torch.load(src, map_location="cpu", weights_only=False)
    entry = blob["modules"]["mvs"]
    entry["state_dict"] = {k: v.half() if v.is_floating_point() else v for k, v in entry["state_dict"].items()}
    blob["modules"] = {"mvs": entry}
    blob["meta"] = {**blob.get("meta", {}), "ablation_budget": meta}
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_suffix(".tmp")
    torch.save(blob, tmp)
    tmp.replace(dst)


def has_budget(path: Path, wanted: dict) -> bool:
    if not path.is_file():
        return False
    return torch.load(path, map_location="cpu", weights_only=False).get("meta", {}).get("ablation_budget") == wanted


def summary(run: Path) -> dict:
    """Logged seconds, the mean of the last training losses and the warm start of a finished run."""
    history = json.loads((run / "history.json").read_text())
    train = history.get("train", [])
    last = [float(e["loss"]) for e in train[-3:] if "loss" in e]
    log = (run / "train.log").read_text() if (run / "train.log").is_file() else ""
    warm = [line.split(" - ", 1)[-1] for line in log.splitlines() if "takes" in line and "widened" in line]
    return {"logged_s": round(sum(float(e.get("seconds", 0.0)) for e in train), 1),
            "final_loss": round(sum(last) / len(last), 4) if last else None, "warm_start": warm[-1] if warm else ""}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True, help="training export (python -m smapkit.world.training)")
    ap.add_argument("--work", required=True, type=Path, help="run folders (checkpoints: an interrupted preset resumes)")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--presets", default=",".join(PRESETS), help=f"comma-separated, of {', '.join(PRESETS)}")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    names = [p for p in a.presets.split(",") if p]
    unknown = sorted(set(names) - set(PRESETS))
    if unknown:
        raise SystemExit(f"unknown presets {unknown}; presets: {', '.join(PRESETS)}")
    wanted = budget(a)
    saved = a.out / "ablation_weights.json"
    rows = json.loads(saved.read_text())["presets"] if saved.is_file() else {}
    for preset in names:
        dst = WEIGHTS / "ablations" / f"{preset}.pt"
        if has_budget(dst, wanted) and preset in rows:
            print(f"[ablation_weights] {preset}: {dst} has this budget, skipped", flush=True)
            continue
        run = a.work / preset
        print(f"[ablation_weights] {preset}: training into {run}", flush=True)
        subprocess.run(train_command(preset, a, run), check=True)
        half_precision_mvs(run / "weights.pt", dst, wanted)
        rows[preset] = {**summary(run), "file": str(dst.relative_to(ROOT)), "megabytes": round(dst.stat().st_size / 1e6, 2)}
        meta = report_meta()
        result = {"meta": meta, "budget": wanted, "presets": rows}
        table = [[p, r["final_loss"], r["logged_s"], r["megabytes"], r["warm_start"]] for p, r in rows.items()]
        body = report_markdown(
            "Ablation presets trained at one budget", meta,
            f"Each preset: {wanted['steps']} steps of batch {wanted['batch_size']}, {wanted['train_sources']} sources, "
            f"lr {wanted['lr']} (cosine, {wanted['warmup_steps']} warm-up steps), seed {wanted['seed']}, from "
            f"`weights/{wanted['init']}` (`train.init_partial=true`) with the frozen completion network of "
            f"`weights/{wanted['completion']}`, on `{wanted['train']}`; the final weights, nothing chosen. "
            "Scored by `python benchmarks/tables.py ablation` (tables_ablation.md).",
            markdown_table(["preset", "final training loss (its own loss: not comparable across models)", "logged s (shared cores)", "MB", "warm start"], table))
        write_results(a.out, "ablation_weights", result, body)


if __name__ == "__main__":
    main()
