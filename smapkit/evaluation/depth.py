"""Depth metrics (Eigen et al.), as reported by SimpleRecon and SimpleMapping.

Protocol:
    * Pixels count when the ground truth is valid: finite, ``> min_depth`` and, when
      ``max_depth`` is given, ``<= max_depth`` (the EuRoC protocol caps at 3 m).
    * The prediction is resized to the ground-truth size with nearest neighbour
      (pixel-centre aligned) when the sizes differ.
    * Pixels where the prediction is invalid (``<= 0`` or not finite) are left out of the
      error metrics and reported instead as ``valid_pred_fraction`` = share of valid-GT
      pixels with a valid prediction (the Atlas / NeuralRecon "completeness" of rendered
      depth). A network that always predicts positive depth (SimpleRecon) thus scores on
      every valid-GT pixel; depth rendered from a fused mesh with holes is not rewarded or
      punished through ``log 0``, and its holes show in ``valid_pred_fraction``.

Keys (fractions in [0, 1] for ``delta_*``): abs_diff, abs_rel, sq_rel, rmse, rmse_log,
delta_1.05, delta_1.10, delta_1.25, valid_pred_fraction.
"""
from __future__ import annotations

import math

import numpy as np

METRIC_KEYS = ("abs_diff", "abs_rel", "sq_rel", "rmse", "rmse_log",
               "delta_1.05", "delta_1.10", "delta_1.25")


def resize_nearest(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of an HxW array to ``height`` x ``width`` (pixel centres)."""
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    rows = np.minimum(((np.arange(height) + 0.5) * h / height).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(width) + 0.5) * w / width).astype(np.int64), w - 1)
    return image[rows[:, None], cols[None, :]]


def depth_metrics(pred: np.ndarray, gt: np.ndarray, max_depth: float | None = None,
                  min_depth: float = 1e-3) -> dict:
    """Depth errors of one frame.

    Args:
        pred: (H', W') predicted depth in metres, 0 = invalid; resized to ``gt``'s size.
        gt: (H, W) ground-truth depth in metres, 0 = invalid.
        max_depth: ground truth beyond this is ignored (None = no cap).
        min_depth: ground truth at or below this is invalid.

    Returns:
        The METRIC_KEYS (NaN when no pixel has both valid ground truth and a valid
        prediction), ``valid_pred_fraction`` and ``valid_pixels`` (pixels scored).
    """
    gt = np.asarray(gt, dtype=np.float64)
    if gt.ndim != 2 or np.ndim(pred) != 2:
        raise ValueError(f"pred and gt must be HxW, got {np.shape(pred)} and {gt.shape}")
    pred = resize_nearest(np.asarray(pred), *gt.shape).astype(np.float64)
    valid_gt = np.isfinite(gt) & (gt > min_depth)
    if max_depth is not None:
        valid_gt &= gt <= max_depth
    valid_pred = np.isfinite(pred) & (pred > 0)
    mask = valid_gt & valid_pred
    n_gt = int(valid_gt.sum())
    out = {"valid_pred_fraction": float(mask.sum() / n_gt) if n_gt else math.nan,
           "valid_pixels": int(mask.sum())}
    if not mask.any():
        out.update({k: math.nan for k in METRIC_KEYS})
        return out
    p, g = pred[mask], gt[mask]
    diff = p - g
    ratio = np.maximum(p / g, g / p)
    out.update({
        "abs_diff": float(np.mean(np.abs(diff))),
        "abs_rel": float(np.mean(np.abs(diff) / g)),
        "sq_rel": float(np.mean(diff * diff / g)),
        "rmse": float(np.sqrt(np.mean(diff * diff))),
        "rmse_log": float(np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2))),
        "delta_1.05": float(np.mean(ratio < 1.05)),
        "delta_1.10": float(np.mean(ratio < 1.10)),
        "delta_1.25": float(np.mean(ratio < 1.25)),
    })
    return out


class DepthAccumulator:
    """Averages per-frame metrics over frames (the per-frame mean the papers report).

    Error metrics average over frames with at least one scored pixel; ``valid_pred_fraction``
    averages over every frame with valid ground truth (so a frame whose prediction is empty
    counts as 0 there). Frames without valid ground truth are counted in ``skipped``.
    """

    def __init__(self, max_depth: float | None = None, min_depth: float = 1e-3) -> None:
        self.max_depth = max_depth
        self.min_depth = min_depth
        self._rows: list[dict] = []
        self.skipped = 0

    def add(self, pred: np.ndarray, gt: np.ndarray) -> dict:
        """Score one frame, remember it, and return its metrics."""
        m = depth_metrics(pred, gt, self.max_depth, self.min_depth)
        if math.isnan(m["valid_pred_fraction"]):
            self.skipped += 1
        else:
            self._rows.append(m)
        return m

    def __len__(self) -> int:
        """Frames with pixels scored."""
        return sum(r["valid_pixels"] > 0 for r in self._rows)

    def result(self) -> dict:
        """Mean metrics plus ``frames`` (frames scored) and ``frames_skipped`` (frames
        without valid ground truth or without a single valid prediction there).

        Raises:
            ValueError: when no frame had a pixel to score (callers omit the group then).
        """
        scored = [r for r in self._rows if r["valid_pixels"] > 0]
        if not scored:
            raise ValueError("no frame had pixels with valid ground truth and prediction")
        out = {k: float(np.mean([r[k] for r in scored])) for k in METRIC_KEYS}
        out["valid_pred_fraction"] = float(np.mean([r["valid_pred_fraction"] for r in self._rows]))
        out["frames"] = len(scored)
        out["frames_skipped"] = self.skipped + len(self._rows) - len(scored)
        return out
