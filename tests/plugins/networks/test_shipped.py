"""The shipped weights (weights/spa.pt, weights/simplerecon.pt), each plugin at its default
config, beat the prior alone on three rendered keyframes (those before the shared suite's)."""
import numpy as np
import pytest

from smapkit.testing import build, completer_scores, mvs_scores, window_with_sources


@pytest.fixture(scope="module")
def windows():
    return [window_with_sources(reference=k) for k in (-2, -3, -4)]  # the suite scores the last one


def test_completer_spa_beats_the_constant_median_prior(windows):
    """Mean absolute error over the keyframes: measured 0.289 m against the constant median of
    the sparse points' 0.638 m (0.45); limit 0.55 x."""
    spa = build("completer", "spa")
    errors = np.array([completer_scores(spa, w.reference)[1:] for w in windows])
    err, constant = errors.mean(axis=0)
    assert err < 0.55 * constant, f"mean error {err:.3f} m, the constant median prior's {constant:.3f} m"


# AbsRel over the keyframes, measured: spa 0.0624 against its completer=spa prior's 0.0952 (0.66);
# simplerecon (which takes no prior) 0.0944 against the completer=interp prior's 0.1409 (0.67);
# against completer=spa's prior it is about even on these small frames (0.094 vs 0.095)
@pytest.mark.parametrize("mvs, completer, max_ratio, max_abs_rel", [("spa", "spa", 0.75, 0.075),
                                                                    ("simplerecon", "interp", 0.8, 0.11)])
def test_the_shipped_mvs_network_beats_the_prior_it_is_given(windows, mvs, completer, max_ratio, max_abs_rel):
    network, prior = build("mvs", mvs), build("completer", completer)
    scores = [mvs_scores(network, w, prior)[2] for w in windows]
    assert min(s["coverage"] for s in scores) > 0.9
    abs_rel, prior_abs_rel = (np.mean([s[k] for s in scores]) for k in ("abs_rel", "prior_abs_rel"))
    assert abs_rel < max_abs_rel and abs_rel < max_ratio * prior_abs_rel, \
        f"AbsRel {abs_rel:.4f}, the prior's {prior_abs_rel:.4f}"
