import cv2
import numpy as np
import pytest

from smapkit.world import image_stats as st


def _power_law_noise(n: int, beta: float, rng) -> np.ndarray:
    """(n, n) image with power spectrum ~ 1/f^beta, scaled to grey levels around 128."""
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.fftfreq(n)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    spec = (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))) * f ** (-beta / 2)
    spec[0, 0] = 0
    img = np.real(np.fft.ifft2(spec))
    return 128 + 30 * img / img.std()


@pytest.mark.parametrize("beta", [0.0, 2.0, 3.0])
def test_spectrum_slope_of_power_law_noise(beta):
    rng = np.random.default_rng(0)
    g = _power_law_noise(320, beta, rng)
    assert st.spectrum_slope(g) == pytest.approx(-beta, abs=0.15)


def test_gradient_flat_share_and_fast_on_simple_images():
    flat = np.full((240, 320), 100.0)
    assert st.mean_gradient(flat) == 0.0
    assert st.flat_share(flat) == 1.0
    assert st.fast_per_10k(flat) == 0.0
    ramp = np.tile(np.arange(320, dtype=np.float64) * 0.5, (240, 1))  # 0.5 grey levels / px
    assert st.mean_gradient(ramp) == pytest.approx(0.5)
    assert st.flat_share(ramp) == 1.0
    steep = ramp * 8                                                    # 4 grey levels / px
    assert st.flat_share(steep) == 0.0
    # bright 12 px squares on a dark ground: FAST fires once at each of their 4 corners (a
    # little noise breaks the exact score ties that OpenCV's non-max suppression drops)
    y, x = np.mgrid[0:240, 0:320]
    squares = np.where((x % 40 >= 14) & (x % 40 < 26) & (y % 40 >= 14) & (y % 40 < 26), 220.0, 40.0)
    squares += np.random.default_rng(0).uniform(-2, 2, squares.shape)
    n_corners = 4 * (320 // 40) * (240 // 40)
    n = st.fast_per_10k(squares) * squares.size / 1e4
    assert 0.9 * n_corners <= n <= 1.5 * n_corners


def test_frame_stats_resizes_to_analysis_width():
    rng = np.random.default_rng(1)
    big = np.clip(_power_law_noise(640, 2.0, rng), 0, 255).astype(np.uint8)
    rgb = np.repeat(big[..., None], 3, axis=2)
    g = st.to_analysis_gray(rgb)
    assert g.shape == (320, 320)
    s = st.frame_stats(rgb)
    assert set(s) == set(st.STAT_NAMES)
    assert s["spectrum_slope"] == pytest.approx(-2.0, abs=0.3)


def test_real_frames_match_documented_ranges(shared_data):
    """The numbers the realism benchmark reports for the real data (EuRoC V1_01 cam0)."""
    path = sorted((shared_data / "euroc_v101_micro/mav0/cam0/data").glob("*.png"))[40]
    s = st.frame_stats(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))
    assert -2.4 < s["spectrum_slope"] < -2.1
    assert 70 < s["fast_per_10k"] < 100
    assert 0.25 < s["flat_share"] < 0.4
