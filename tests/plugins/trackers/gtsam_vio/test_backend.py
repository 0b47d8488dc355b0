"""The backend's shared Levenberg-Marquardt settings (``lm_params``)."""
import numpy as np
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


def _window(reject_in_next_update: bool):
    """A visual-only backend over two keyframes 0.3 m apart seeing 40 points, one observation
    of landmark 0 in keyframe 1 moved by 25 px (an outlier)."""
    import gtsam

    from smapkit.core.types import PinholeCamera
    from smapkit_plugins.trackers.gtsam_vio.backend import Backend, State

    cam = PinholeCamera(640, 480, 400.0, 400.0, 319.5, 239.5)
    backend = Backend(BackendConfig(reject_in_next_update=reject_in_next_update), cam, np.eye(4), inertial=False)
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-1, 1, 40), rng.uniform(-0.8, 0.8, 40), rng.uniform(2, 4, 40)])

    def pose(x):
        T = np.eye(4)
        T[0, 3] = x
        return T

    def uv(T, p):
        q = p - T[:3, 3]
        return np.array([400.0 * q[0] / q[2] + 319.5, 400.0 * q[1] / q[2] + 239.5])

    T0, T1 = pose(0.0), pose(0.3)
    none = State(T0, np.zeros(3), gtsam.imuBias.ConstantBias())
    backend.add_keyframe(0, none, prior={"pose": (1e-4, 1e-4)})
    views = {j: {0: uv(T0, p), 1: uv(T1, p) + (np.array([25.0, 0.0]) if j == 0 else 0.0)}
             for j, p in enumerate(points)}
    backend.add_keyframe(1, State(T1, np.zeros(3), none.bias), motion_prior=(T1, 0.01, 0.01),
                         new_landmarks={j: (points[j], views[j]) for j in range(40)})
    backend.update()
    return backend, T1, pose, uv, points


def _projections(backend) -> list[tuple[int, int]]:
    """(keyframe key, landmark key) of every projection factor in the smoother's graph."""
    import gtsam

    factors = backend.smoother.getFactors()
    return [tuple(f.keys()) for f in (factors.at(i) for i in range(factors.size()))
            if isinstance(f, gtsam.GenericProjectionFactorCal3_S2)]


@pytest.mark.parametrize("deferred", [False, True])
def test_outliers_leave_the_graph_at_once_or_with_the_next_keyframe(deferred):
    import gtsam

    from smapkit_plugins.trackers.gtsam_vio.backend import State

    from smapkit_plugins.trackers.gtsam_vio.backend import L, X

    backend, T1, pose, uv, points = _window(deferred)
    outlier = (X(1), L(0))
    assert outlier in _projections(backend)
    assert backend.reject_outliers() == {0}
    assert 1 not in backend.landmarks[0]["kfs"]            # bookkeeping at once either way
    assert (outlier in _projections(backend)) == deferred   # the factor: gone now, or still in until ...
    T2 = pose(0.6)
    backend.add_keyframe(2, State(T2, np.zeros(3), gtsam.imuBias.ConstantBias()), motion_prior=(pose(0.3), 0.01, 0.01),
                         observations={j: uv(T2, p) for j, p in enumerate(points)})
    backend.update()
    assert outlier not in _projections(backend)              # ... the next keyframe's update
    assert len(_projections(backend)) == len(backend.obs) == 3 * 40 - 1   # the graph holds what the bookkeeping says
