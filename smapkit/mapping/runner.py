"""Build the stages from a composed config, run the pipeline, write the run outputs.

Outputs (the contract: docs/architecture.md, "Run outputs"), all in ``output_dir``:
``mesh.ply``, ``trajectory.txt`` (TUM), ``keyframes/`` (16-bit mm depth PNGs with poses,
written as each keyframe is fused, so an interrupted run keeps them) and ``metrics.json``
(written atomically, last).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from smapkit.core.capabilities import PreparingStage, StageTiming, PluginStats, declared
from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import Dataset, DepthCompleter, MVSNet, Tracker
from smapkit.core.registry import GROUPS, Registry, resolve_target, default_registry
from smapkit.mapping.pipeline import Pipeline
from smapkit.mapping.policy import StopRequest
from smapkit.mapping.final_poses import RefusionSettings
from smapkit.mapping.results import MappedKeyframe, Observer, RunResult

log = logging.getLogger(__name__)


def build_stage(cfg: DictConfig, group: str, registry: Registry | None = None) -> tuple[str, Any]:
    """``(plugin name, instance)`` of the plugin whose config dataclass ``cfg[group]`` holds."""
    registry = registry or default_registry()
    if OmegaConf.is_missing(cfg, group) or cfg[group] is None:
        raise SmapkitError(f"no {group} chosen; pick one with {group}=<name> "
                           f"(available: {', '.join(registry.specs(group))})")
    node = cfg[group]
    config_type = OmegaConf.get_type(node)
    if config_type is None or config_type is dict:
        raise SmapkitError(f"the {group} config is a plain mapping, not a plugin config; "
                           f"choose a plugin with {group}=<name>")
    spec = registry.spec_for_config(group, config_type)
    missing = [k for k in node if OmegaConf.is_missing(node, k)]
    if missing:
        raise SmapkitError(f"{group}={spec.name} needs {', '.join(f'{group}.{k}' for k in missing)}; "
                           f"add {group}.{missing[0]}=... to the command line")
    return spec.name, resolve_target(spec.target)(OmegaConf.to_object(node))


def build_dataset(cfg: DictConfig, registry: Registry | None = None) -> Dataset:
    return build_stage(cfg, "dataset", registry)[1]


def run(cfg: DictConfig, output_dir: Path, registry: Registry | None = None,
        observers: list[Observer] = (), stop: StopRequest | None = None) -> dict:
    """Run the configured system on its dataset; returns the metrics written to disk.

    Every output is written on every way out of the pipeline: a finished run, a stop request
    (``stop``, the CLI's signal handlers) or a crash. A crash re-raises its error (a
    :class:`smapkit.mapping.policy.StageError` names the plugin and keyframe) after writing.
    """
    from smapkit.mapping.resume import Checkpointer, Resume
    from smapkit.io.metrics import write_metrics_json
    from smapkit.io.ply import write_mesh_ply
    from smapkit.io.trajectory import write_tum_trajectory
    from smapkit.io import depth as depth_io
    from smapkit.mapping.export import write_run_exports
    from smapkit.mapping.viewer import run_observers
    from smapkit.core.memory import keep_freed_memory

    registry = registry or default_registry()
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    _seed_everything(int(cfg.seed))
    threads = _thread_budget(cfg)
    keep_freed = bool(cfg.pipeline.get("keep_freed_memory", True)) and keep_freed_memory()
    built = {}
    for g in GROUPS:
        built[g] = build_stage(cfg, g, registry)
        if g == "tracker":   # before the networks load: a bad rig or option stops at once
            name, tracker = built["tracker"]
            _check_rig(built["dataset"][1], tracker)
            if _tracker_process(cfg, tracker):
                from smapkit.mapping.tracker_process import process_tracker
                built["tracker"] = name, process_tracker(name, OmegaConf.to_object(cfg.tracker), tracker,
                                                         opencv_threads=threads.get("opencv"),
                                                         keep_freed_memory=keep_freed)
    names = {g: name for g, (name, _) in built.items()}
    stages = {g: instance for g, (_, instance) in built.items()}
    log.info("stages: %s", ", ".join(f"{g}={n}" for g, n in names.items()))
    _check_prior_features(stages, names, registry)
    prepare_ms = _prepare(stages)

    keyframes_dir = output_dir / "keyframes"

    def write_keyframe(mapped: MappedKeyframe) -> None:
        kf = mapped.keyframe
        depth_io.write_keyframe(keyframes_dir, kf.timestamp_ns, mapped.prediction.depth,
                                kf.world_T_cam, kf.camera)

    opts = cfg.pipeline
    ui = run_observers(cfg, output_dir, stages["dataset"])  # progress report, viewer=rerun
    resume = Resume(cfg, cfg.resume) if cfg.get("resume") else None
    fuser_loaded = resume.load_map(stages["fuser"], names["fuser"]) if resume else False
    checkpointer = (Checkpointer(cfg, output_dir, stages["fuser"], names["fuser"])
                    if int(opts.checkpoint_every) > 0 else None)
    pipeline = Pipeline(ui.dataset, stages["tracker"], stages["keyframes"], ui.completer(stages["completer"]),
                        stages["mvs"], stages["fuser"], parallel=bool(opts.parallel),
                        queue_size=int(opts.queue_size), depth_workers=int(opts.depth_workers),
                        sparse_max_depth=float(opts.sparse_max_depth),
                        sparse_max_reproj_error=float(opts.sparse_max_reproj_error),
                        mesh_every=int(opts.mesh_every) if observers or ui.wants_meshes else 0,
                        mesh_every_s=float(opts.mesh_every_s) if observers or ui.wants_meshes else 0.0,
                        mesh_in_background=bool(opts.mesh_in_background), mesh_nice=int(opts.mesh_nice),
                        max_frames=opts.max_frames,
                        observers=list(observers) + ui.observers, on_keyframe=write_keyframe,
                        on_stage_error=str(opts.on_stage_error),
                        max_consecutive_failures=int(opts.max_consecutive_failures),
                        backlog=str(opts.backlog), grace_s=float(opts.grace_s), stop=stop, names=names,
                        checkpoint_every=int(opts.checkpoint_every), on_checkpoint=checkpointer,
                        restored=resume.restored if resume else None, fuser_loaded=fuser_loaded,
                        playback_rate=float(opts.playback_rate), read_ahead=int(opts.read_ahead),
                        refusion=RefusionSettings(min_move_m=float(opts.refuse_min_move_m),
                                                  scale_depth=bool(opts.refuse_scale_depth))
                        if opts.refuse_moved else None, final_trajectory=bool(opts.final_trajectory))
    if stop is not None:
        stop.phase = "running"
    crash: BaseException | None = None
    try:
        result = pipeline.run()
    except BaseException as exc:  # written below, then raised again
        crash, result = exc, pipeline.result
    finally:
        if stop is not None:
            stop.phase = "writing"
    if prepare_ms:
        result.timings_ms["prepare"] = prepare_ms
    ui.close(result)
    log.info("tracked %d frames, %d keyframes, %d mapped, %.1f s wall", result.frames,
             result.keyframes_total, len(result.mapped), result.wall_s)
    if result.faults.get("total"):
        log.warning("stage failures: %s", ", ".join(f"{g}: {n}" for g, n in result.faults["counts"].items()))

    if result.refusion.get("moved"):   # keyframes/ as fused again: final poses, scaled depth
        (keyframes_dir / "poses.txt").unlink(missing_ok=True)
        for mapped in result.mapped:
            write_keyframe(mapped)
    write_tum_trajectory(output_dir / "trajectory.txt", *result.tracked_trajectory())
    if result.mesh is not None:
        write_mesh_ply(output_dir / "mesh.ply", result.mesh)
    extra = {"resumed_from": str(resume.run_dir), "restored_keyframes": len(resume.restored),
             "resume_map_loaded": fuser_loaded,
             "resume_max_pose_change_m": resume.check_trajectory(result)} if resume else {}
    if checkpointer is not None:
        extra["checkpoints"] = checkpointer.count
    extra["threads"] = threads
    extra["keep_freed_memory"] = keep_freed
    if isinstance(stages["keyframes"], PluginStats):
        extra["keyframe_selection"] = stages["keyframes"].stats()
    if crash is not None:
        extra["error"] = f"{type(crash).__name__}: {crash}"
    # counts and timing first (cheap), so a second kill during scoring still leaves a metrics.json
    metrics = _metrics(cfg, stages["dataset"], result, {}, names, score_it=False, tracker=stages["tracker"]) | extra
    write_metrics_json(output_dir / "metrics.json", metrics)
    try:
        write_run_exports(output_dir, result, stages["dataset"],   # OBJ/GLB, EuRoC csv, .npy, pictures
                          align=trajectory_alignment(cfg, stages["tracker"]))
    except Exception:
        if crash is None:
            raise
        log.exception("exports of the crashed run failed")
    if crash is None or result.mesh is not None:
        try:
            fused = _render_fused_depth(result, stages["fuser"], keyframes_dir)
            metrics = _metrics(cfg, stages["dataset"], result, fused, names, tracker=stages["tracker"]) | extra
            write_metrics_json(output_dir / "metrics.json", metrics)
        except Exception:
            if crash is None:
                raise
            log.exception("scoring the crashed run failed; metrics.json holds the counts only")
    skipped = stages["dataset"].skipped
    if skipped:
        log.warning("dataset skips: %s", ", ".join(f"{k}: {v}" for k, v in skipped.items()))
    if crash is not None:
        raise crash
    return metrics


def _prepare(stages: dict) -> float:
    """The completer's and the MVS's one-off work for the rig's camera (``PreparingStage``),
    before the timed run; the milliseconds it took (0 when neither prepares)."""
    preparing = [stages[g] for g in ("completer", "mvs") if isinstance(stages[g], PreparingStage)]
    if not preparing:
        return 0.0
    start = time.perf_counter()
    for stage in preparing:
        stage.prepare(stages["dataset"].rig.camera)
    return (time.perf_counter() - start) * 1e3


def _check_prior_features(stages: dict, names: dict[str, str], registry: Registry) -> None:
    """An MVS declaring ``requires_decoder_features`` needs a completer that declares
    ``provides_decoder_features``; otherwise the run is refused with one line."""
    if not declared(stages["mvs"], MVSNet, "requires_decoder_features") or \
            declared(stages["completer"], DepthCompleter, "provides_decoder_features"):
        return
    providers = registry.declaring("completer", "provides_decoder_features")
    choices = ", ".join(f"completer={n}" for n in providers) or "none installed"
    raise SmapkitError(f"mvs={names['mvs']} needs a completer that provides decoder features ({choices}), "
                       f"not completer={names['completer']}"
                       + (f"; add completer={providers[0]}" if providers else ""))


def _render_fused_depth(result: RunResult, fuser, keyframes_dir: Path) -> dict[int, np.ndarray]:
    """Depth of the final fused map at every mapped keyframe ("fused" rows of the paper)."""
    from smapkit.io.depth import write_depth_png

    fused = {}
    for mapped in result.mapped:
        kf = mapped.keyframe
        fused[kf.timestamp_ns] = fuser.render_depth(kf.camera, kf.world_T_cam)
        write_depth_png(keyframes_dir / "fused" / f"{kf.timestamp_ns}.png", fused[kf.timestamp_ns])
    return fused


def trajectory_alignment(cfg: DictConfig, tracker=None) -> str:
    """The alignment a run scores its trajectory with: ``evaluation.trajectory_align``, or Sim3
    for a tracker that declares ``scale_observable = False`` while that is the default se3."""
    align = str(cfg.evaluation.trajectory_align)
    if tracker is not None and align == "se3" and not declared(tracker, Tracker, "scale_observable"):
        return "sim3"
    return align


def _metrics(cfg: DictConfig, dataset: Dataset, result: RunResult, fused: dict[int, np.ndarray],
             names: dict[str, str], score_it: bool = True, tracker=None) -> dict:
    """The metrics of a run. A tracker may add ``stats()`` (its state counts, under
    ``"tracker"``; :class:`~smapkit.core.capabilities.PluginStats`) and ``stage_timing_ms()``
    (e.g. ``backend`` per keyframe, into ``timing_ms``; :class:`~smapkit.core.capabilities.StageTiming`).
    The trajectory is scored on the frames tracked ``ok``; a tracker that declares
    ``scale_observable = False`` is scored with Sim3 unless another alignment than the default
    se3 is configured. Keyframe depth is scored against the scorer's copy of the ground truth
    (:class:`MappedKeyframe`'s ``gt_*``), which no stage saw."""
    from smapkit.io.depth import KeyframeRecord

    metrics: dict[str, Any] = {"dataset": getattr(dataset, "name", names["dataset"]),
                               "plugins": names, "frames": result.frames,
                               "keyframes": result.keyframes_total, "mapped_keyframes": len(result.mapped)}
    if result.interrupted:
        metrics["interrupted"] = True
        metrics["signal"] = result.stop_reason
    metrics["faults"] = result.faults
    metrics["backlog"] = result.backlog
    if result.playback:
        metrics["playback"] = result.playback
    metrics["memory"] = {"peak_rss_mb": result.peak_rss_mb}
    if cfg.evaluation.enabled and score_it:
        kfs = [m.keyframe for m in result.mapped]
        views = [(k.timestamp_ns, k.camera, m.gt_world_T_cam, m.gt_depth) for k, m in zip(kfs, result.mapped)]
        records = [KeyframeRecord(k.timestamp_ns, m.prediction.depth, k.world_T_cam, k.camera,
                                  fused.get(k.timestamp_ns)) for k, m in zip(kfs, result.mapped)]
        trajectory = result.tracked_trajectory()
        not_ok = result.frames - len(trajectory[0])
        trajectory = trajectory if len(trajectory[0]) else None
        cfg = OmegaConf.merge(cfg, {"evaluation": {"trajectory_align": trajectory_alignment(cfg, tracker)}})
        metrics.update(score(cfg, dataset, views, trajectory, records, result.mesh))
        if "trajectory" in metrics:
            metrics["trajectory"]["frames_not_ok"] = int(not_ok)
            metrics["trajectory"]["frames_recovered"] = int(result.recovered_frames)
            metrics["trajectory"]["frames_corrected"] = int(result.frames_corrected)
    timing = {k: round(v, 3) for k, v in result.timings_ms.items()}
    if isinstance(tracker, StageTiming):
        timing.update({k: round(v, 3) for k, v in tracker.stage_timing_ms().items() if k not in timing})
    if isinstance(tracker, PluginStats):
        metrics["tracker"] = tracker.stats()
    if result.frames and result.wall_s > 0:
        timing["per_frame"] = round(result.wall_s * 1e3 / result.frames, 3)
        timing["fps"] = round(result.frames / result.wall_s, 3)
        timing["realtime_factor"] = round(result.sensor_duration_s / result.wall_s, 4)
    metrics["timing_ms"] = timing
    if result.latency_s or result.latency_late_s:
        metrics["latency"] = _latency_summary(result.latency_s)
        if result.latency_late_s:
            metrics["latency"]["posed_late"] = _latency_summary(result.latency_late_s)
    if result.observer_meshes:
        metrics["observer_meshes"] = result.observer_meshes
    if result.refusion:
        metrics["refusion"] = result.refusion
    if result.held:
        metrics["held"] = result.held
    metrics["wall_s"] = round(result.wall_s, 3)
    return metrics


def score(cfg: DictConfig, dataset: Dataset, views, trajectory, records, mesh) -> dict:
    """The ``metrics.json`` groups of a run against ``dataset``'s ground truth.

    Args:
        views: per mapped keyframe ``(timestamp_ns, camera, gt_world_T_cam | None, gt_depth | None)``;
            the views with ground truth also cull the GT points to what the cameras saw.
        trajectory: ``(ts_ns (N,), world_T_cam (N, 4, 4))`` or None.
        records: keyframe depth records (:class:`smapkit.io.depth.KeyframeRecord`).
    """
    from smapkit.evaluation import GroundTruth, score_run

    ev = cfg.evaluation
    seen = [v for v in views if v[2] is not None and v[3] is not None]
    points, reference = dataset.groundtruth_points(), "dataset ground truth"
    if points is None and seen and ev.get("reference_mesh", True):  # real data: fuse its sensor depth
        from smapkit.evaluation.reference import sensor_depth_reference
        found = sensor_depth_reference(dataset, fuser=str(ev.get("reference_fuser", "torch_tsdf")))
        if found is not None:
            points, reference = found.points, found.description
    gt = GroundTruth(
        trajectory=dataset.groundtruth_trajectory(),
        depth_by_ts={ts: d for ts, _, _, d in views if d is not None} or None,
        points=points,
        cameras=[v[1] for v in seen] or None,
        camera_poses=np.stack([v[2] for v in seen]) if seen else None,
        cull_depth_maps=[v[3] for v in seen] or None,
        max_depth=ev.depth_max, name=getattr(dataset, "name", ""))
    out = score_run(trajectory, records, mesh, gt, align=str(ev.trajectory_align),
                    mesh_samples=int(ev.mesh_samples), threshold=float(ev.mesh_threshold),
                    seed=int(cfg.seed))
    if "mesh" in out:
        out["mesh"]["reference"] = reference
    return out


def evaluate_run_dir(run_dir: Path, registry: Registry | None = None) -> dict:
    """Score a finished run directory again, rebuilding its dataset from ``.hydra/``."""
    from smapkit.mapping.config import compose_config
    from smapkit.io.depth import read_keyframes
    from smapkit.io.ply import read_mesh_ply
    from smapkit.io.trajectory import read_tum_trajectory

    run_dir = Path(run_dir)
    overrides_file = run_dir / ".hydra" / "overrides.yaml"
    if not overrides_file.is_file():
        raise SmapkitError(f"{run_dir} is not a smapkit run directory: {overrides_file} is missing")
    cfg = compose_config(list(OmegaConf.load(overrides_file)), registry)
    dataset = build_dataset(cfg, registry)
    records = read_keyframes(run_dir / "keyframes")
    by_ts = {r.timestamp_ns: r for r in records}
    views = {}
    for frame in dataset:
        if frame.timestamp_ns in by_ts:
            views[frame.timestamp_ns] = (frame.timestamp_ns, by_ts[frame.timestamp_ns].camera,
                                         frame.gt_world_T_cam, frame.gt_depth)
    if len(views) < len(records):
        log.warning("%d keyframes of the run are not frames of the dataset", len(records) - len(views))
    trajectory = read_tum_trajectory(run_dir / "trajectory.txt")
    mesh = read_mesh_ply(run_dir / "mesh.ply")
    metrics = {"dataset": getattr(dataset, "name", ""), "frames": int(len(trajectory[0])),
               "keyframes": len(records)}
    metrics.update(score(cfg, dataset, list(views.values()), trajectory, records, mesh))
    return metrics


def _latency_summary(seconds: list[float]) -> dict:
    """``p50_s``, ``p95_s``, ``max_s`` and ``keyframes`` of latencies (zeros when none)."""
    x = np.asarray(seconds, np.float64)
    if not x.size:
        return {"p50_s": 0.0, "p95_s": 0.0, "max_s": 0.0, "keyframes": 0}
    return {"p50_s": round(float(np.percentile(x, 50)), 4), "p95_s": round(float(np.percentile(x, 95)), 4),
            "max_s": round(float(x.max()), 4), "keyframes": int(x.size)}


def _check_rig(dataset, tracker) -> None:
    """Stop before the networks load when the tracker says it cannot work on the dataset's rig
    (:class:`~smapkit.core.capabilities.RigCheckingTracker`)."""
    from smapkit.core.capabilities import RigCheckingTracker

    if isinstance(tracker, RigCheckingTracker):
        problem = tracker.rig_problem(dataset.rig)
        if problem:
            raise SmapkitError(problem)


def _tracker_process(cfg: DictConfig, tracker: Tracker) -> bool:
    """``pipeline.tracker_process``: auto (the tracker's ``own_process``), true or false."""
    choice = str(cfg.pipeline.get("tracker_process", "auto")).lower()
    if choice not in ("auto", "true", "false"):
        raise SmapkitError(f"pipeline.tracker_process must be auto, true or false, got {choice!r}")
    return declared(tracker, Tracker, "own_process") if choice == "auto" else choice == "true"


def _thread_budget(cfg: DictConfig) -> dict:
    """Apply ``pipeline.threads`` once, at the start of the run; the effective counts."""
    from smapkit.core.devices import set_thread_budget

    budget = cfg.pipeline.get("threads") or {}
    return set_thread_budget(budget.get("torch"), budget.get("opencv"), budget.get("open3d"))


def _seed_everything(seed: int) -> None:
    import random

    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
