"""The end of a run at the final poses: the trajectory's rows (``pipeline.final_trajectory``)
and the map fused again (``pipeline.refuse_moved``).

Trajectory: a keyframe's row in ``trajectory.txt`` is the pose it was tracked at, while the
tracker's sliding window and history batches go on refining it in the
:class:`~smapkit.core.interfaces.KeyframeMap`; :func:`correct_trajectory` moves the rows with
the keyframes' corrections since (on the default sequence with ``gtsam_vio`` the map keyframes'
poses were 0.97 cm from the truth against 1.54 cm for their rows).

Re-fusion:
A visual-inertial tracker keeps refining keyframe poses after their depth was predicted and fused: its
history batches correct the start's scale by several per cent and move early keyframes by
centimetres (``tracker=gtsam_vio``'s ``refine_after_s``). The fused map keeps them where they
were. At the end of a run, when a keyframe's pose in the :class:`~smapkit.core.interfaces.KeyframeMap`
has moved since it was fused or since its depth was predicted, the fuser is emptied (:class:`~smapkit.core.capabilities.ResettableFuser`)
and every mapped keyframe is fused again at its final pose, its depth multiplied by its
window's scale change.

Depth predicted from a window of posed views (plane sweep, the networks' cost volumes, the
sparse landmarks they complete) scales with the window's baselines: a window whose poses were
all a factor ``s`` too small gives depth ``s`` too small. The scale change of a keyframe is the
median over its MVS sources of ``|t(ref -> src)|`` at the final poses over the same at the
poses its depth was predicted with (:func:`window_scale`); a keyframe without sources keeps
its depth.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from smapkit.core.geometry import interpolate_corrections, rotation_angle_deg
from smapkit.core.interfaces import Fuser, KeyframeMap
from smapkit.mapping.results import MappedKeyframe, RunResult

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefusionSettings:
    """``pipeline.refuse_*``: what counts as a move, and the largest scale change applied."""

    min_move_m: float = 0.005
    min_move_deg: float = 0.2
    max_scale_change: float = 1.5
    scale_depth: bool = True
    """Multiply each keyframe's depth by its window's scale change (False: fused as predicted)."""


def window_scale(window_poses: np.ndarray | None, final_poses: np.ndarray | None, min_baseline_m: float = 0.01) -> float:
    """Median ratio of the reference-to-source baselines, final over predicted (1.0 without
    sources). ``window_poses``, ``final_poses``: (V, 4, 4) world_T_cam, reference first;
    sources whose predicted baseline is below ``min_baseline_m`` carry no scale."""
    if window_poses is None or final_poses is None or len(window_poses) < 2:
        return 1.0
    ratios = []
    for old, new in zip(window_poses[1:], final_poses[1:]):
        before = np.linalg.norm((np.linalg.inv(window_poses[0]) @ old)[:3, 3])
        after = np.linalg.norm((np.linalg.inv(final_poses[0]) @ new)[:3, 3])
        if before >= min_baseline_m:
            ratios.append(after / before)
    return float(np.median(ratios)) if ratios else 1.0


def bounded_window_scale(window_poses: np.ndarray | None, poses: np.ndarray | None,
                         max_change: float) -> tuple[float, bool]:
    """:func:`window_scale`, or ``(1.0, True)`` (rejected) beyond ``[1 / max_change, max_change]``:
    a source posed by another start, not a refinement."""
    s = window_scale(window_poses, poses)
    return (s, False) if 1 / max_change <= s <= max_change else (1.0, True)


def pose_change(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between two world_T_cam poses."""
    delta = np.linalg.inv(a) @ b
    return float(np.linalg.norm(b[:3, 3] - a[:3, 3])), float(rotation_angle_deg(delta[:3, :3]))


def refuse_at_final_poses(mapped: list[MappedKeyframe], fuser: Fuser, pose_of: Callable[[int], np.ndarray | None],
                          settings: RefusionSettings = RefusionSettings()) -> tuple[list[MappedKeyframe], dict]:
    """Fuse ``mapped`` again into the emptied ``fuser`` when any keyframe moved.

    Args:
        mapped: the fused keyframes, in fusion order, each with its image, its confidence and
            ``window_poses`` kept (the pipeline keeps them while ``refuse_moved`` is on).
        pose_of: a keyframe id's final pose (None when the map no longer has it: kept).
        settings: a move from the fused pose of ``min_move_m`` or ``min_move_deg`` counts;
            scale changes beyond ``[1 / max_scale_change, max_scale_change]`` are not applied
            (kept at 1, counted: a source posed by another start, not a refinement).

    Returns:
        the keyframes as fused now (final pose, scaled depth) and the ``metrics.json`` group
        ``refusion``: ``keyframes``, ``moved``, ``max_move_m``, ``scale_min``, ``scale_max``,
        ``scale_rejected``, ``ms`` (``moved: 0`` and nothing fused again when none moved).
    """
    t0 = time.perf_counter()
    finals, moves = [], []

    def final_of(keyframe_id: int, fallback: np.ndarray) -> np.ndarray:
        pose = pose_of(keyframe_id)
        return fallback if pose is None else np.asarray(pose, np.float64)

    for m in mapped:
        final = final_of(m.keyframe.keyframe_id, m.keyframe.world_T_cam)
        finals.append(final)
        since = [m.keyframe.world_T_cam] + ([m.window_poses[0]] if m.window_poses is not None else [])
        changes = [pose_change(T, final) for T in since]      # since fusion, and since its depth was predicted
        moves.append((max(d for d, _ in changes), max(a for _, a in changes)))
    moved = sum(d >= settings.min_move_m or a >= settings.min_move_deg for d, a in moves)
    stats = {"keyframes": len(mapped), "moved": int(moved),
             "max_move_m": round(max((d for d, _ in moves), default=0.0), 4)}
    if not moved:
        return mapped, {**stats, "ms": round((time.perf_counter() - t0) * 1e3, 1)}
    scales, rejected = [], 0
    for m, final in zip(mapped, finals):
        final_window = None
        if m.window_poses is not None:
            final_window = np.stack([final] + [final_of(k, old) for k, old in zip(m.source_ids, m.window_poses[1:])])
        s, out_of_bounds = bounded_window_scale(m.window_poses, final_window, settings.max_scale_change) \
            if settings.scale_depth else (1.0, False)
        rejected += out_of_bounds
        scales.append(s)
    fuser.reset()
    out = []
    for m, final, s in zip(mapped, finals, scales):
        kf, pred = m.keyframe, m.prediction
        depth = (pred.depth * np.float32(s)).astype(np.float32)
        image = kf.image if kf.image is not None else np.full((*depth.shape, 3), 128, np.uint8)
        fuser.integrate(depth, image, kf.camera, final, confidence=pred.confidence)
        out.append(replace(m, keyframe=replace(kf, world_T_cam=final), prediction=replace(pred, depth=depth)))
    stats.update(scale_min=round(min(scales), 4), scale_max=round(max(scales), 4), scale_rejected=rejected,
                 ms=round((time.perf_counter() - t0) * 1e3, 1))
    log.info("fused %d keyframes again at their final poses (%d moved, up to %.3f m; depth scaled x%.3f-x%.3f)",
             len(mapped), moved, stats["max_move_m"], stats["scale_min"], stats["scale_max"])
    return out, stats


def refuse_run(result: RunResult, fuser: Fuser, keyframe_map: KeyframeMap, settings: RefusionSettings,
               fuser_name: str) -> BaseException | None:
    """:func:`refuse_at_final_poses` on a finished run's keyframes (``result.mapped`` and
    ``result.refusion`` replaced), at their poses in ``keyframe_map``; then their images and
    confidences are dropped. A resumed run (restored keyframes) is left as it is. Returns the
    fuser's error, logged, or None."""
    if any(m.restored for m in result.mapped):
        result.refusion = {"skipped": "resumed run"}
        return None

    def pose_of(keyframe_id):
        try:
            return keyframe_map.get(keyframe_id).world_T_cam
        except KeyError:
            return None
    error = None
    try:
        result.mapped, result.refusion = refuse_at_final_poses(result.mapped, fuser, pose_of, settings)
    except Exception as exc:
        log.error("%s failed to fuse the keyframes again at their final poses: %s: %s", fuser_name,
                  type(exc).__name__, exc)
        error = exc
    result.mapped = [replace(m, keyframe=replace(m.keyframe, image=None), prediction=replace(m.prediction, confidence=None))
                     for m in result.mapped]
    return error


def correct_trajectory(timestamps_ns: list[int], world_T_cam: list[np.ndarray], tracking_ok: list[bool],
                       keyframes: list[tuple[int, np.ndarray]], tolerance: float = 1e-9) -> int:
    """Move the trajectory's rows (in place) with the corrections of the keyframes since they
    were tracked (``pipeline.final_trajectory``).

    A keyframe's correction is ``final @ inv(row)``, its pose in the map now over the row its
    frame got when tracked (or recovered). The rows tracked ``ok`` from the first keyframe's
    frame to the last's are moved by the corrections interpolated in time
    (:func:`~smapkit.core.geometry.interpolate_corrections`), so a keyframe's row becomes its
    map pose; rows before the first and after the last keyframe stay (a correction carried
    over seconds would be a guess). Returns how many rows moved (0 when no keyframe moved by
    more than ``tolerance``).

    Args:
        keyframes: ``(timestamp_ns, final world_T_cam)`` of the map's keyframes.
    """
    row_of = {int(t): i for i, t in enumerate(timestamps_ns)}
    anchors = sorted((int(t), np.asarray(T, np.float64)) for t, T in keyframes
                     if int(t) in row_of and tracking_ok[row_of[int(t)]])
    if len(anchors) < 2:
        return 0
    times = np.array([t for t, _ in anchors], np.int64)
    corrections = np.stack([T @ np.linalg.inv(world_T_cam[row_of[t]]) for t, T in anchors])
    if np.abs(corrections - np.eye(4)).max() <= tolerance:
        return 0
    rows = [i for i, t in enumerate(timestamps_ns) if tracking_ok[i] and times[0] <= int(t) <= times[-1]]
    moved = interpolate_corrections(np.array([timestamps_ns[i] for i in rows], np.int64), times, corrections)
    for i, C in zip(rows, moved):
        world_T_cam[i] = C @ world_T_cam[i]
    return len(rows)
