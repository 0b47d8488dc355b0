"""``python -m smapkit.adapt [run overrides] [adapt.KEY=VALUE ...]``: adapt the networks to a
recording without ground truth, then map it with the adapted weights.

1. The configured tracker and keyframe selector run over the dataset (as in a mapping run)
   and every keyframe window is kept, stripped of its ground truth: what adaptation sees is
   the images, the tracker's poses and the tracker's sparse points, never dense depth.
2. The MVS plugin fine-tunes itself on those windows (it must offer ``adapt``, the
   :class:`~smapkit.core.capabilities.AdaptableMVS` capability; ``mvs=spa`` does, see
   :mod:`smapkit_plugins.networks.adaptation`) and writes ``adapted.pt``.
3. The same configuration maps the recording with ``mvs.weights`` and ``completer.weights``
   set to ``adapted.pt``; ground truth, when the dataset has it, is used for scoring only.

Outputs in ``adapt.out`` (default ``outputs/adapt/<date>/<time>``): ``adapted.pt``,
``adapt.json`` (options, windows, the loss over all windows before and after, the step history) and every output of a mapping run
(``metrics.json``, ``mesh.ply``, ...). Exit status as ``python -m smapkit``: 0, or 2 with one
line for a user error.

    python -m smapkit.adapt dataset=euroc dataset.path=my_walk completer=spa mvs=spa adapt.steps=200
"""
from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

from smapkit.core.capabilities import AdaptableMVS
from smapkit.core.errors import SmapkitError
from smapkit.core.progress import Progress

log = logging.getLogger("smapkit.adapt")

PREFIX = "adapt."
APP_KEYS = ("out",)


def split_arguments(argv: list[str]) -> tuple[list[str], dict[str, str], dict[str, str]]:
    """(run overrides, adaptation options, app options ``adapt.out``) of a command line."""
    run, options, app = [], {}, {}
    for arg in argv:
        if arg.startswith(PREFIX):
            key, sep, value = arg[len(PREFIX):].partition("=")
            if not sep or not key:
                raise SmapkitError(f"malformed option {arg!r}; write adapt.KEY=VALUE")
            (app if key in APP_KEYS else options)[key] = value
        else:
            run.append(arg)
    return run, options, app


def collect_windows(cfg, registry=None) -> list:
    """Every keyframe window with sources that the configured tracker and selector make on
    the dataset, without ground truth, as in a mapping run: ``keyframe_windows(...,
    ground_truth=False)`` hands the frames' ground truth only to a tracker declaring
    ``reads_ground_truth`` and the windows' keyframes carry none (``gt_*`` None)."""
    from smapkit.core.interfaces import keyframe_windows
    from smapkit.mapping.runner import build_dataset, build_stage

    dataset = build_dataset(cfg, registry)
    _, tracker = build_stage(cfg, "tracker", registry)
    _, selector = build_stage(cfg, "keyframes", registry)
    limit = cfg.pipeline.get("max_frames")
    total = len(dataset) if limit is None else min(len(dataset), int(limit))
    with Progress(total, "collecting windows", "frame", cfg.progress.interval_s, enabled=cfg.progress.enabled) as shown:
        windows = keyframe_windows(_Counting(dataset, shown), tracker, selector, limit, ground_truth=False)
        return [w for w in windows if w.sources]


class _Counting:
    """``dataset`` (its rig and frames), counting into ``progress`` each frame the tracker took."""

    def __init__(self, dataset, progress: Progress) -> None:
        self.rig, self._dataset, self._progress = dataset.rig, dataset, progress

    def __iter__(self):
        for frame in self._dataset:
            yield frame
            self._progress.update()


def adapt(run_overrides: list[str], options: dict[str, str], out_dir: Path) -> dict:
    """Collect, adapt, map; returns the mapping run's metrics."""
    from smapkit.core.memory import keep_freed_memory
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_stage, run

    cfg = compose_config(run_overrides)
    if cfg.pipeline.get("keep_freed_memory", True):
        keep_freed_memory()   # as the mapping run will (smapkit/core/memory.py)
    mvs_name, mvs = build_stage(cfg, "mvs")
    if not isinstance(mvs, AdaptableMVS):
        raise SmapkitError(f"mvs={mvs_name} cannot adapt itself (no adapt method); use mvs=spa")
    completer_name, completer = build_stage(cfg, "completer")
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    windows = collect_windows(cfg)
    if not windows:
        raise SmapkitError("the tracker made no keyframe window with sources on this dataset; nothing to adapt on")
    log.info("adapting mvs=%s + completer=%s on %d keyframe windows", mvs_name, completer_name, len(windows))
    weights = out_dir / "adapted.pt"
    result = mvs.adapt(windows, completer, options, weights)
    record = {"run_overrides": run_overrides, "options": options, "windows": len(windows),
              "reference_keyframes": [w.reference.keyframe_id for w in windows],
              "seconds": round(time.perf_counter() - t0, 1), "weights": str(weights), **result}
    (out_dir / "adapt.json").write_text(json.dumps(record, indent=2))
    mapped_cfg = compose_config([*run_overrides, f"mvs.weights={weights}", f"completer.weights={weights}"])
    return run(mapped_cfg, out_dir)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    try:
        run_overrides, options, app = split_arguments(argv)
        out = Path(app.get("out") or Path("outputs") / "adapt" / time.strftime("%Y-%m-%d/%H-%M-%S"))
        metrics = adapt(run_overrides, options, out)
    except SmapkitError as exc:
        print(f"smapkit.adapt: error: {exc}", file=sys.stderr)
        return 2
    depth = metrics.get("depth", {}) if isinstance(metrics, dict) else {}
    print(f"adapted and mapped into {out}" + (f": AbsRel {depth['abs_rel']:.4f}" if "abs_rel" in depth else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
