"""The KLT frontend of the GTSAM trackers: corner strength where it is needed, tracks with ids."""
import cv2
import numpy as np

from smapkit_plugins.trackers.gtsam_vio.frontend import Frontend, FrontendConfig, min_eigenvalue_at


def _textured(seed: int, h: int = 120, w: int = 160) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (h, w)).astype(np.uint8), (5, 5), 1.2)


def test_min_eigenvalue_at_pixels_is_opencvs_full_map_there():
    gray = _textured(0)
    rng = np.random.default_rng(1)
    rows, cols = rng.integers(2, gray.shape[0] - 2, 500), rng.integers(2, gray.shape[1] - 2, 500)
    full = cv2.cornerMinEigenVal(gray, 3)[rows, cols]
    assert np.abs(full).max() > 1e-3     # a textured image: the comparison means something
    np.testing.assert_allclose(min_eigenvalue_at(gray, rows, cols), full, rtol=1e-4, atol=1e-9)


def test_tracks_keep_their_ids_across_a_small_shift():
    gray = _textured(2)
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    frontend = Frontend(FrontendConfig(max_features=60), K, 160, 120)
    first = frontend.process(gray)
    second = frontend.process(np.roll(gray, 2, axis=1))   # the scene moved 2 px right
    assert len(first) >= 20 and second.tracked >= 0.8 * len(first)
    _, a, b = np.intersect1d(first.ids, second.ids, return_indices=True)
    moved = second.uv[b] - first.uv[a]
    inside = first.uv[a, 0] < 150                          # away from the wrapped column
    np.testing.assert_allclose(np.median(moved[inside], axis=0), [2.0, 0.0], atol=0.1)
