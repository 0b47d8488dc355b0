"""The backend's shared Levenberg-Marquardt settings (``lm_params``)."""
import pytest

pytest.importorskip("gtsam")

from smapkit_plugins.trackers.gtsam_vio.backend import BackendConfig, lm_params  # noqa: E402


def test_lm_params_carry_iterations_tolerance_and_damping():
    p = lm_params(7, diagonal_damping=True)
    assert p.getMaxIterations() == 7
    assert p.getRelativeErrorTol() == pytest.approx(1e-6) and p.getAbsoluteErrorTol() == pytest.approx(1e-6)
    assert p.getDiagonalDamping()
    assert lm_params(7, tolerance=1e-4).getRelativeErrorTol() == pytest.approx(1e-4)   # backend.lm_tolerance
    q = lm_params(30, tolerance=None)       # GTSAM's own tolerances (the start's bundle adjustment)
    assert q.getRelativeErrorTol() == pytest.approx(1e-5) and not q.getDiagonalDamping()


def test_damping_is_off_by_default():
    assert BackendConfig().lm_diagonal_damping is False
