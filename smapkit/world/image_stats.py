"""Per-frame image statistics that compare synthetic frames with real ones.

Every statistic works on a grayscale float image at a fixed analysis width
(:data:`ANALYSIS_WIDTH` = 320 px, aspect kept), so that real and synthetic frames of any
resolution are measured alike. :func:`frame_stats` returns all of them at once.

Definitions (fixed, so numbers stay comparable between runs):
- ``spectrum_slope``: slope of a least-squares line through log10 power vs log10 spatial
  frequency of the radially averaged power spectrum of the Hann-windowed, mean-free image,
  over the band ``SLOPE_BAND`` (cycles / pixel at 320 px width). Natural images: about -2;
  white noise: 0.
- ``mean_gradient``: mean of ``sqrt(gx^2 + gy^2)`` with central differences, in grey levels
  (0..255) per pixel.
- ``flat_share``: share of pixels whose gradient magnitude is below ``FLAT_THRESHOLD``
  grey levels per pixel.
- ``fast_per_10k``: OpenCV FAST-9 corners (threshold ``FAST_THRESHOLD``, non-max
  suppression on) per 10,000 pixels.
"""
from __future__ import annotations

import cv2
import numpy as np

ANALYSIS_WIDTH = 320
SLOPE_BAND = (0.02, 0.25)      # cycles / pixel
FLAT_THRESHOLD = 2.0           # grey levels / pixel
FAST_THRESHOLD = 15            # grey levels
STAT_NAMES = ("spectrum_slope", "mean_gradient", "flat_share", "fast_per_10k")


def to_analysis_gray(image: np.ndarray, width: int = ANALYSIS_WIDTH) -> np.ndarray:
    """HxW or HxWx3 (uint8 RGB or float 0..255) -> float64 gray (h, width), aspect kept.

    Downscaling uses area averaging; an image already ``width`` wide is not resampled.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.float32), cv2.COLOR_RGB2GRAY)
    img = img.astype(np.float32)
    h, w = img.shape
    if w != width:
        new_h = max(1, int(round(h * width / w)))
        interp = cv2.INTER_AREA if w > width else cv2.INTER_LINEAR
        img = cv2.resize(img, (width, new_h), interpolation=interp)
    return img.astype(np.float64)


def radial_power_spectrum(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radially averaged power spectrum of an HxW float image.

    Returns (freq (K,) cycles/pixel, power (K,)), one bin per integer radius of the
    (square-padded) spectrum, DC excluded.
    """
    g = gray - gray.mean()
    h, w = g.shape
    win = np.outer(np.hanning(h), np.hanning(w))
    n = max(h, w)
    spec = np.abs(np.fft.fftshift(np.fft.fft2(g * win, s=(n, n)))) ** 2
    yy, xx = np.indices((n, n))
    r = np.hypot(yy - n // 2, xx - n // 2).astype(np.int64)
    counts = np.bincount(r.ravel())
    sums = np.bincount(r.ravel(), weights=spec.ravel())
    k = np.arange(1, n // 2)
    return k / n, sums[k] / np.maximum(counts[k], 1)


def spectrum_slope(gray: np.ndarray, band: tuple[float, float] = SLOPE_BAND) -> float:
    """Log-log slope of the radially averaged power spectrum over ``band`` (cycles/pixel)."""
    f, p = radial_power_spectrum(gray)
    keep = (f >= band[0]) & (f <= band[1]) & (p > 0)
    if keep.sum() < 3:
        return float("nan")
    slope, _ = np.polyfit(np.log10(f[keep]), np.log10(p[keep]), 1)
    return float(slope)


def gradient_magnitude(gray: np.ndarray) -> np.ndarray:
    """HxW central-difference gradient magnitude (grey levels per pixel)."""
    gy, gx = np.gradient(gray)
    return np.hypot(gx, gy)


def mean_gradient(gray: np.ndarray) -> float:
    return float(gradient_magnitude(gray).mean())


def flat_share(gray: np.ndarray, threshold: float = FLAT_THRESHOLD) -> float:
    """Share of pixels with gradient magnitude below ``threshold``."""
    return float((gradient_magnitude(gray) < threshold).mean())


def fast_per_10k(gray: np.ndarray, threshold: int = FAST_THRESHOLD) -> float:
    """FAST-9 corners (non-max suppressed) per 10,000 pixels."""
    u8 = np.clip(np.round(gray), 0, 255).astype(np.uint8)
    det = cv2.FastFeatureDetector_create(threshold=threshold, nonmaxSuppression=True)
    return 1e4 * len(det.detect(u8, None)) / u8.size


def frame_stats(image: np.ndarray) -> dict[str, float]:
    """All statistics of one frame (uint8 RGB/gray of any size), measured at 320 px width."""
    g = to_analysis_gray(image)
    return {"spectrum_slope": spectrum_slope(g), "mean_gradient": mean_gradient(g),
            "flat_share": flat_share(g), "fast_per_10k": fast_per_10k(g)}
