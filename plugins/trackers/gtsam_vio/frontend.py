"""Visual frontend of the GTSAM trackers: KLT feature tracks with persistent ids.

Per frame (:meth:`Frontend.process`):

1. pyramidal Lucas-Kanade from the previous frame, started at the position a rotation
   predicts (the gyro's ``prev_R_cur``, when given): fast turns stay inside the search window;
2. forward-backward check: a track survives when tracking it back lands within
   ``fb_threshold_px`` of where it started, inside the image border;
3. RANSAC on the epipolar geometry of the two frames (fundamental matrix on the undistorted
   pixels, ``ransac_threshold_px``), skipped when the image barely moved (degenerate);
4. new Shi-Tomasi corners when the track count drops, spread by a grid: each cell of
   ``grid_cols x grid_rows`` takes corners until it holds its share of ``max_features``, at
   least ``min_distance_px`` from every track.

A track keeps its id for as long as it is tracked; a lost point that is detected again gets a
new id. The tracker turns ids into landmark ids, so shared ids between keyframes are shared
landmarks.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass
class FrontendConfig:
    max_features: int = 160
    """Tracks kept per frame."""
    grid_cols: int = 8
    grid_rows: int = 6
    """Bucketing grid of new detections."""
    min_distance_frac: float = 0.035
    """Minimum distance between tracks as a fraction of the image width (752 px: 26 px)."""
    quality_level: float = 0.005
    """Shi-Tomasi quality relative to the strongest corner."""
    refill_ratio: float = 0.85
    """Detect new corners when fewer than this fraction of ``max_features`` are tracked."""
    klt_window: int = 21
    klt_levels: int = 3
    klt_iterations: int = 20
    fb_threshold_px: float = 1.0
    """Forward-backward consistency threshold."""
    ransac_threshold_px: float = 1.0
    """Epipolar RANSAC threshold (fundamental matrix, pixels)."""
    border_px: int = 4
    """Tracks closer than this to the image border are dropped."""


@dataclass
class FrameTracks:
    """Tracks of one frame: ``ids`` (N,) int64, ``uv`` (N, 2) float64, and statistics."""

    ids: np.ndarray
    uv: np.ndarray
    tracked: int = 0          # tracks continued from the previous frame
    detected: int = 0         # new tracks started in this frame
    lost_klt: int = 0         # dropped by KLT status or the forward-backward check
    lost_ransac: int = 0      # dropped as epipolar outliers
    flow_px: float = 0.0      # median image motion of the continued tracks
    texture: float = 0.0      # fraction of the grid cells with a usable corner response
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.ids.size)


def to_gray(image: np.ndarray) -> np.ndarray:
    """HxW uint8 gray of an HxW gray or HxWx3 RGB image (other dtypes clipped to uint8)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.nan_to_num(img.astype(np.float32)), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[:, :, 0]
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_RGBA2GRAY)
        else:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def min_eigenvalue_at(gray: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``cv2.cornerMinEigenVal(gray, 3)`` (3x3 block, Sobel aperture 3) at the (N,) pixels
    ``rows``, ``cols`` of an HxW uint8 image, computed there only (the full-image map was about
    0.9 ms of the frontend's 8.7 ms a frame at 640x480, one thread). Pixels closer than 2 px to
    the border are clamped inwards (the detector's mask keeps corners further in)."""
    h, w = gray.shape
    rows = np.clip(np.asarray(rows, np.int64), 2, h - 3)[:, None, None] + np.arange(-2, 3)[None, :, None]
    cols = np.clip(np.asarray(cols, np.int64), 2, w - 3)[:, None, None] + np.arange(-2, 3)[None, None, :]
    p = gray[rows, cols].astype(np.float32)                        # (N, 5, 5)
    scale = np.float32(1.0 / (4 * 3 * 255.0))                      # OpenCV's: 2^(aperture-1) * block * 255
    dx = (p[:, :-2, 2:] - p[:, :-2, :-2] + 2 * (p[:, 1:-1, 2:] - p[:, 1:-1, :-2]) + p[:, 2:, 2:] - p[:, 2:, :-2]) * scale
    dy = (p[:, 2:, :-2] - p[:, :-2, :-2] + 2 * (p[:, 2:, 1:-1] - p[:, :-2, 1:-1]) + p[:, 2:, 2:] - p[:, :-2, 2:]) * scale
    a, b, c = 0.5 * (dx * dx).sum((1, 2)), (dx * dy).sum((1, 2)), 0.5 * (dy * dy).sum((1, 2))
    return (a + c) - np.sqrt((a - c) ** 2 + b * b)


class Frontend:
    """KLT tracker with persistent ids (see the module docstring)."""

    def __init__(self, config: FrontendConfig, K: np.ndarray, width: int, height: int) -> None:
        self.cfg = config
        self.K = np.asarray(K, np.float64)
        self.K_inv = np.linalg.inv(self.K)
        self.width, self.height = int(width), int(height)
        self.min_distance = max(5.0, config.min_distance_frac * self.width)
        self.win = (config.klt_window, config.klt_window)
        self.criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, config.klt_iterations, 0.01)
        self.next_id = 0
        self.reset()

    def reset(self) -> None:
        """Forget every track (the next frame starts fresh ones; ids keep counting)."""
        self.prev_pyr = None
        self.ids = np.zeros(0, np.int64)
        self.uv = np.zeros((0, 2))

    # ------------------------------------------------------------------------------
    def process(self, image: np.ndarray, prev_R_cur: np.ndarray | None = None) -> FrameTracks:
        """Track into ``image`` (gray or RGB). ``prev_R_cur``: camera rotation since the last
        frame (rotation of the current camera in the previous one), or None."""
        gray = to_gray(image)
        if gray.shape != (self.height, self.width):
            raise ValueError(f"image is {gray.shape[1]}x{gray.shape[0]}, the camera "
                             f"{self.width}x{self.height}")
        pyr = gray   # OpenCV 5's Python binding takes images only (it builds the pyramids)
        out = FrameTracks(np.zeros(0, np.int64), np.zeros((0, 2)))
        if self.prev_pyr is not None and self.ids.size:
            ids, uv, out = self._track(pyr, prev_R_cur, out)
        else:
            ids, uv = np.zeros(0, np.int64), np.zeros((0, 2))
        if ids.size < self.cfg.refill_ratio * self.cfg.max_features:
            new_uv, texture = self._detect(gray, uv, self.cfg.max_features - ids.size)
            new_ids = np.arange(self.next_id, self.next_id + len(new_uv), dtype=np.int64)
            self.next_id += len(new_uv)
            ids = np.concatenate([ids, new_ids])
            uv = np.concatenate([uv, new_uv]) if len(new_uv) else uv
            out.detected = int(len(new_uv))
            out.texture = texture
        else:
            out.texture = 1.0
        self.prev_pyr, self.ids, self.uv = pyr, ids, uv
        out.ids, out.uv = ids.copy(), uv.copy()
        return out

    def drop(self, ids_to_drop) -> None:
        """Stop tracking these ids (outliers found by the backend)."""
        if len(ids_to_drop) and self.ids.size:
            keep = ~np.isin(self.ids, np.asarray(list(ids_to_drop), np.int64))
            self.ids, self.uv = self.ids[keep], self.uv[keep]

    # ------------------------------------------------------------------------------
    def _predict(self, uv: np.ndarray, prev_R_cur: np.ndarray | None) -> np.ndarray:
        if prev_R_cur is None:
            return uv.copy()
        rays = np.column_stack([uv, np.ones(len(uv))]) @ self.K_inv.T
        rot = rays @ np.asarray(prev_R_cur)            # cur_R_prev @ ray, row-wise
        z = rot[:, 2]
        pred = (rot @ self.K.T)[:, :2] / np.where(np.abs(z) < 1e-6, 1e-6, z)[:, None]
        bad = (z < 1e-3) | ~np.isfinite(pred).all(1)
        pred[bad] = uv[bad]
        return pred

    def _inside(self, uv: np.ndarray) -> np.ndarray:
        b = self.cfg.border_px
        return ((uv[:, 0] >= b) & (uv[:, 0] <= self.width - 1 - b) & (uv[:, 1] >= b)
                & (uv[:, 1] <= self.height - 1 - b))

    def _track(self, pyr, prev_R_cur, out: FrameTracks):
        p0 = self.uv.astype(np.float32).reshape(-1, 1, 2)
        p1 = self._predict(self.uv, prev_R_cur).astype(np.float32).reshape(-1, 1, 2)
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self.prev_pyr, pyr, p0, p1, winSize=self.win,
                                             maxLevel=self.cfg.klt_levels, criteria=self.criteria, flags=flags)
        ok = st.reshape(-1).astype(bool) & np.isfinite(p1.reshape(-1, 2)).all(1)
        if ok.any():
            p0b = p0.copy()
            back, st2, _ = cv2.calcOpticalFlowPyrLK(pyr, self.prev_pyr, p1, p0b, winSize=self.win,
                                                    maxLevel=self.cfg.klt_levels, criteria=self.criteria,
                                                    flags=flags)
            fb = np.linalg.norm(back.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
            ok &= st2.reshape(-1).astype(bool) & (fb < self.cfg.fb_threshold_px)
        uv1 = p1.reshape(-1, 2).astype(np.float64)
        ok &= self._inside(np.nan_to_num(uv1, nan=-1e6))
        out.lost_klt = int((~ok).sum())
        ids, uv0, uv1 = self.ids[ok], self.uv[ok], uv1[ok]
        if ids.size:
            out.flow_px = float(np.median(np.linalg.norm(uv1 - uv0, axis=1)))
        if ids.size >= 12 and out.flow_px > 0.5:
            _, mask = cv2.findFundamentalMat(uv0.astype(np.float32), uv1.astype(np.float32), cv2.FM_RANSAC,
                                             self.cfg.ransac_threshold_px, 0.99)
            if mask is not None and mask.size == ids.size:
                inl = mask.reshape(-1).astype(bool)
                if inl.sum() >= 8:
                    out.lost_ransac = int((~inl).sum())
                    ids, uv1 = ids[inl], uv1[inl]
        out.tracked = int(ids.size)
        return ids, uv1, out

    def _detect(self, gray: np.ndarray, uv: np.ndarray, budget: int) -> tuple[np.ndarray, float]:
        """Up to ``budget`` new corners spread over the grid; also the textured-cell share."""
        cfg = self.cfg
        if budget <= 0:
            return np.zeros((0, 2)), 1.0
        mask = np.full(gray.shape, 255, np.uint8)
        b = cfg.border_px + 1
        mask[:b], mask[-b:], mask[:, :b], mask[:, -b:] = 0, 0, 0, 0
        r = int(round(self.min_distance))
        for u, v in uv:
            cv2.circle(mask, (int(round(u)), int(round(v))), r, 0, -1)
        corners = cv2.goodFeaturesToTrack(gray, maxCorners=int(4 * cfg.max_features), qualityLevel=cfg.quality_level,
                                          minDistance=self.min_distance, mask=mask, blockSize=3)
        n_cells = cfg.grid_cols * cfg.grid_rows
        if corners is None:
            return np.zeros((0, 2)), 0.0
        c = corners.reshape(-1, 2).astype(np.float64)
        # corners too weak in absolute terms are image noise (a blank wall): drop them
        s = min_eigenvalue_at(gray, np.round(c[:, 1]).astype(int), np.round(c[:, 0]).astype(int))
        c = c[s > 1e-4]
        cell_w, cell_h = self.width / cfg.grid_cols, self.height / cfg.grid_rows

        def cell_of(p):
            return (np.minimum((p[:, 1] // cell_h).astype(int), cfg.grid_rows - 1) * cfg.grid_cols
                    + np.minimum((p[:, 0] // cell_w).astype(int), cfg.grid_cols - 1))

        counts = np.bincount(cell_of(uv), minlength=n_cells) if len(uv) else np.zeros(n_cells, int)
        textured = np.unique(cell_of(c)).size if len(c) else 0
        cap = int(np.ceil(cfg.max_features / n_cells)) + 1
        keep = []
        for i, cell in enumerate(cell_of(c).tolist() if len(c) else []):
            if counts[cell] < cap:
                counts[cell] += 1
                keep.append(i)
                if len(keep) >= budget:
                    break
        return c[keep], float(textured) / n_cells


@dataclass
class KeyframeTracks:
    """The tracks of one keyframe (the tracker's window and the moving start's)."""

    kf_id: int
    t_ns: int
    ids: np.ndarray      # (N,) track ids
    uv: np.ndarray       # (N, 2) pixels
