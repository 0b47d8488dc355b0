"""``keyframes=penalty``: SimpleMapping's MVS keyframe selection (paper, "Keyframe Selection",
with the official release's details from ANCHORS.md).

For the reference keyframe (the newest of the window) the sources are picked among the
``candidate_pool`` keyframes inserted before it (DeepVideoMVS's buffer of 30; later keyframes
are never used, so the threaded and sequential pipelines agree):

1. candidates: keyframes covisible with the reference, weight ``w > w_max / covis_min_divisor``
   (``w_max`` = the largest weight among the pool), and pose distance
   ``sqrt(t^2 + R^2) >= p_th``. The paper's text says keyframes with distance *greater* than
   ``p_th`` are eliminated; the official code keeps those ``>= p_th`` (a minimum baseline),
   and smapkit follows the code.
2. penalty (DeepVideoMVS; the paper's eq.): ``R^2 + alpha (t - t_th)^2`` with
   ``R^2 = 2/3 tr(I - R)``, ``alpha = 5`` if ``t <= t_th`` else 1, plus ``weak_penalty``
   when ``w < w_max / covis_weak_divisor``. ``t`` and ``R`` are the terms of
   :func:`smapkit.core.geometry.pose_distance` of ``ref_T_src``.
3. the ``num_sources`` lowest penalties are the sources, best first.

Fewer candidates than ``num_sources``: ``fallback="last"`` (official) takes the
``num_sources`` newest earlier keyframes instead, ``"fill"`` tops the candidates up with the
newest others, ``"none"`` waits (returns None). With fewer than ``min_sources`` sources the
window is None (MVS waits).

Beyond the paper, ``skip_covered`` (off by default) gives no window to a reference whose view
the last ``coverage_window`` references with a window already cover
(:func:`smapkit_plugins.selectors.coverage.view_coverage`): the keyframe stays a source for
later windows but gets no depth of its own. ``stats()`` counts the windows and the skips
(``metrics.json``'s ``keyframe_selection``).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import invert_pose, pose_distance
from smapkit.core.interfaces import KeyframeMap, KeyframeSelector, PluginSpec
from smapkit.core.types import KeyframeWindow
from smapkit_plugins.selectors.coverage import view_coverage

_FALLBACKS = ("last", "fill", "none")


@dataclass
class PenaltySelectorConfig:
    """SimpleMapping's covisibility + pose-penalty source selection."""

    num_sources: int = 7
    """Source keyframes per window (window of 8 = reference + 7)."""
    min_sources: int = 2
    """Return no window (MVS waits) with fewer sources than this."""
    candidate_pool: int = 30
    """Only the last N keyframes before the reference are considered."""
    p_th: float = 0.20
    """Candidates need pose distance >= p_th (official code; see the module docstring)."""
    t_th: float = 0.25
    """Preferred baseline in metres: the translation term of the penalty is 0 there."""
    covis_min_divisor: float = 3.0
    """Candidates need covisibility weight > max weight / this."""
    covis_weak_divisor: float = 2.5
    """Candidates with weight < max weight / this get ``weak_penalty`` added."""
    weak_penalty: float = 2.0
    """Penalty added for weak covisibility."""
    fallback: str = "last"
    """Too few candidates: "last" (newest keyframes), "fill" (top up), "none" (wait)."""
    skip_covered: float = 0.0
    """No window (no depth) for a reference whose view coverage by the last ``coverage_window``
    references with a window is at least this share; 0 maps every keyframe (the paper)."""
    coverage_window: int = 8
    """How many of the latest references with a window the coverage test looks at."""
    coverage_min_views: int = 2
    """A point of the reference's view is covered when this many of them see it."""


def penalty(ref_T_src: np.ndarray, t_th: float = 0.25) -> float:
    """DeepVideoMVS penalty of a relative pose: ``R^2 + alpha (t - t_th)^2``."""
    _, t, r = pose_distance(ref_T_src)
    alpha = 5.0 if t <= t_th else 1.0
    return r * r + alpha * (t - t_th) ** 2


class PenaltySelector(KeyframeSelector):
    """Reference + the lowest-penalty covisible keyframes; see the module docstring."""

    def __init__(self, config: PenaltySelectorConfig | None = None) -> None:
        self.config = cfg = config or PenaltySelectorConfig()
        if cfg.fallback not in _FALLBACKS:
            raise SmapkitError(f"keyframes=penalty: fallback={cfg.fallback!r} is not one of "
                               f"{', '.join(_FALLBACKS)}")
        if cfg.num_sources < 1 or cfg.candidate_pool < 1:
            raise SmapkitError("keyframes=penalty: num_sources and candidate_pool must be >= 1")
        if not 1 <= cfg.min_sources <= cfg.num_sources:
            raise SmapkitError(f"keyframes=penalty: need 1 <= min_sources <= num_sources, got "
                               f"{cfg.min_sources} and {cfg.num_sources}")
        if not 0.0 <= cfg.skip_covered <= 1.0 or cfg.coverage_window < 1 or cfg.coverage_min_views < 1:
            raise SmapkitError(f"keyframes=penalty: need 0 <= skip_covered <= 1, coverage_window >= 1 and "
                               f"coverage_min_views >= 1, got {cfg.skip_covered}, {cfg.coverage_window} "
                               f"and {cfg.coverage_min_views}")
        self._with_window: deque[int] = deque(maxlen=cfg.coverage_window)
        self._windows = 0
        self._skipped_covered = 0

    @property
    def history(self) -> int:
        """Sources come from the ``candidate_pool`` keyframes before the reference, or (the
        fallbacks) the ``num_sources`` newest ones: older images can be dropped."""
        return max(self.config.candidate_pool, self.config.num_sources)

    def scored_candidates(self, keyframe_map: KeyframeMap, reference_id: int) -> list[tuple[float, int]]:
        """``[(penalty, keyframe_id)]`` of the candidates of ``reference_id``, lowest first."""
        cfg = self.config
        ids = keyframe_map.ids()
        pool = ids[:ids.index(reference_id)][-cfg.candidate_pool:]
        covis = keyframe_map.covisibility(reference_id)
        weights = {k: covis[k] for k in pool if covis.get(k, 0) > 0}
        if not weights:
            return []
        w_max = max(weights.values())
        cam_T_world = invert_pose(keyframe_map.get(reference_id).world_T_cam)
        scored = []
        for k, w in weights.items():
            if w <= w_max / cfg.covis_min_divisor:
                continue
            ref_T_src = cam_T_world @ keyframe_map.get(k).world_T_cam
            if pose_distance(ref_T_src)[0] < cfg.p_th:
                continue
            score = penalty(ref_T_src, cfg.t_th)
            if w < w_max / cfg.covis_weak_divisor:
                score += cfg.weak_penalty
            scored.append((score, k))
        scored.sort()
        return scored

    def select(self, keyframe_map: KeyframeMap, reference_id: int) -> KeyframeWindow | None:
        """Window of ``reference_id`` and up to ``num_sources`` sources, or None to wait."""
        cfg = self.config
        ids = keyframe_map.ids()
        if reference_id not in ids:
            raise SmapkitError(f"keyframes=penalty: keyframe {reference_id} is not in the map")
        earlier = ids[:ids.index(reference_id)]
        if len(earlier) < cfg.min_sources:
            return None
        sources = [k for _, k in self.scored_candidates(keyframe_map, reference_id)][:cfg.num_sources]
        if len(sources) < cfg.num_sources:
            newest = earlier[::-1]
            if cfg.fallback == "last":
                sources = newest[:cfg.num_sources]
            elif cfg.fallback == "fill":
                sources += [k for k in newest if k not in sources][:cfg.num_sources - len(sources)]
            else:
                return None
        if len(sources) < cfg.min_sources:
            return None
        reference = keyframe_map.get(reference_id)
        if cfg.skip_covered > 0:
            recent = [keyframe_map.get(k) for k in self._with_window]
            if len(recent) >= cfg.coverage_min_views and view_coverage(
                    reference, recent, min_views=cfg.coverage_min_views) >= cfg.skip_covered:
                self._skipped_covered += 1
                return None
            self._with_window.append(reference_id)
        self._windows += 1
        return KeyframeWindow(reference, tuple(keyframe_map.get(k) for k in sources))

    def stats(self) -> dict:
        """``{"windows": references given a window, "skipped_covered": references skipped
        because earlier windows covered their view}`` (``metrics.json``: ``keyframe_selection``)."""
        return {"windows": self._windows, "skipped_covered": self._skipped_covered}


SPEC = PluginSpec(name="penalty", config=PenaltySelectorConfig,
                  description="SimpleMapping source selection: covisibility + pose-distance penalty",
                  target=PenaltySelector)
