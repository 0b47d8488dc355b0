"""The network plugins with the shipped weights: completer=spa, mvs=spa and its photometric check."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import sparse_depth_map
from smapkit_plugins.networks.plugins import SpaCompleter, SpaCompleterConfig, SpaMVS, SpaMVSConfig
from smapkit_plugins.mvs.planesweep import PlaneSweepConfig

SIZE = dict(height=96)


@pytest.fixture(scope="module")
def prior(window):
    ref = window.reference
    completer = SpaCompleter(SpaCompleterConfig(device="cpu", **SIZE))
    return completer.complete(ref.image, sparse_depth_map(ref.observations, ref.camera), ref.camera)


def _abs_rel(depth, gt, mask):
    return float(np.mean(np.abs(depth[mask] - gt[mask]) / gt[mask]))


def test_the_photometric_check_keeps_pixels_near_the_network_depth_and_more_accurate(window, prior):
    gt = window.reference.gt_depth
    dense = SpaMVS(SpaMVSConfig(device="cpu", **SIZE)).predict(window, prior)
    assert dense.confidence is None and (dense.depth > 0).all()
    band = 0.2
    checked = SpaMVS(SpaMVSConfig(device="cpu", refine="sweep", **SIZE,
                                  sweep=PlaneSweepConfig(num_planes=24, prior_band=band))).predict(window, prior)
    kept = checked.depth > 0
    assert 0.1 < kept.mean() < 1.0
    assert (checked.confidence[~kept] == 0).all() and (checked.confidence[kept] > 0).all()
    # the sweep reads the network's depth on its own pixel grid, so a kept pixel lies within the
    # band of the network's depth near it (its 3x3 neighbourhood), up to interpolation
    low, high = cv2.erode(dense.depth, np.ones((3, 3))), cv2.dilate(dense.depth, np.ones((3, 3)))
    assert (checked.depth[kept] >= low[kept] / (1 + band) * 0.98).all()
    assert (checked.depth[kept] <= high[kept] * (1 + band) * 1.02).all()
    ratio = checked.depth[kept] / dense.depth[kept]
    assert np.quantile(ratio, 0.001) >= 1 / (1 + band) - 0.02 and np.quantile(ratio, 0.999) <= 1 + band + 0.02
    scored = kept & (gt > 0)
    assert _abs_rel(checked.depth, gt, scored) < _abs_rel(dense.depth, gt, scored)


@pytest.mark.parametrize("floor", [0.0, 0.1])
def test_refine_keep_leaves_the_unconfirmed_network_depth_at_its_confidence(window, prior, floor):
    dense = SpaMVS(SpaMVSConfig(device="cpu", **SIZE)).predict(window, prior)
    checked = SpaMVS(SpaMVSConfig(device="cpu", refine="sweep", **SIZE)).predict(window, prior)
    kept = SpaMVS(SpaMVSConfig(device="cpu", refine="sweep", refine_keep=True, unconfirmed_confidence=floor,
                               **SIZE)).predict(window, prior)
    unconfirmed = checked.depth == 0
    assert unconfirmed.any() and (kept.depth > 0).all()
    np.testing.assert_allclose(kept.depth[unconfirmed], dense.depth[unconfirmed])
    assert (kept.confidence[unconfirmed] == np.float32(floor)).all()
    np.testing.assert_array_equal(kept.depth[~unconfirmed], checked.depth[~unconfirmed])
    np.testing.assert_array_equal(kept.confidence[~unconfirmed], checked.confidence[~unconfirmed])


def test_refine_fill_px_fills_only_the_holes_near_confirmed_pixels(window, prior):
    import cv2

    dense = SpaMVS(SpaMVSConfig(device="cpu", **SIZE)).predict(window, prior)
    checked = SpaMVS(SpaMVSConfig(device="cpu", refine="sweep", **SIZE)).predict(window, prior)
    filled = SpaMVS(SpaMVSConfig(device="cpu", refine="sweep", refine_fill_px=3, unconfirmed_confidence=0.1,
                                 **SIZE)).predict(window, prior)
    confirmed = checked.depth > 0
    near = cv2.dilate(confirmed.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))) > 0
    hole, far = near & ~confirmed, ~near
    assert hole.any() and far.any()
    np.testing.assert_array_equal(filled.depth[confirmed], checked.depth[confirmed])
    np.testing.assert_allclose(filled.depth[hole], dense.depth[hole])
    assert (filled.confidence[hole] == np.float32(0.1)).all() and (filled.depth[far] == 0).all()


def test_refine_fill_from_confirmed_takes_their_mean_where_the_network_agrees(window, prior):
    import cv2

    dense = SpaMVS(SpaMVSConfig(device="cpu", **SIZE)).predict(window, prior)
    checked = SpaMVS(SpaMVSConfig(device="cpu", refine="sweep", **SIZE)).predict(window, prior)
    filled = SpaMVS(SpaMVSConfig(device="cpu", refine="sweep", refine_fill_px=4, refine_fill_from="confirmed",
                                 refine_fill_agree=0.05, **SIZE)).predict(window, prior)
    confirmed = checked.depth > 0
    new = (filled.depth > 0) & ~confirmed
    assert new.any() and (new | confirmed).mean() < 1.0
    np.testing.assert_array_equal(filled.depth[confirmed], checked.depth[confirmed])
    weight = cv2.GaussianBlur(confirmed.astype(np.float32), (0, 0), 2.0)
    mean = cv2.GaussianBlur(np.where(confirmed, checked.depth, 0).astype(np.float32), (0, 0), 2.0) / np.maximum(weight, 1e-6)
    np.testing.assert_allclose(filled.depth[new], mean[new], rtol=1e-5)
    assert (np.abs(filled.depth[new] - dense.depth[new]) <= 0.05 * dense.depth[new] + 1e-6).all()
    near = cv2.dilate(confirmed.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))) > 0
    assert not (new & ~near).any()
    gt = window.reference.gt_depth
    scored = new & (gt > 0)     # planar surfaces between confirmed pixels: the mean beats the network there
    assert _abs_rel(filled.depth, gt, scored) < _abs_rel(dense.depth, gt, scored)


def test_the_fill_needs_a_dense_neighbourhood_and_one_surface_when_asked():
    from smapkit_plugins.networks.plugins import unconfirmed_fill

    network = np.full((40, 40), 2.0, np.float32)
    dense = np.full((40, 40), 2.0, np.float32)
    dense[18:22, 18:22] = 0                          # a small hole in a confirmed wall
    scattered = np.zeros((40, 40), np.float32)
    scattered[::6, ::6] = 2.0                        # the check confirmed one pixel in 36
    for checked, share, filled_any in ((dense, 0.3, True), (scattered, 0.0, True), (scattered, 0.3, False)):
        filled, fill = unconfirmed_fill(network, checked, 8, "confirmed", 0.05, min_share=share)
        assert filled[checked == 0].any() == filled_any, (share, filled_any)
        np.testing.assert_allclose(fill[filled], 2.0, rtol=1e-5)
    edge = np.zeros((40, 40), np.float32)            # confirmed at 2 m left and 2.2 m right of a gap
    edge[:, :18], edge[:, 22:] = 2.0, 2.2
    network = np.full((40, 40), 2.1, np.float32)
    plain, _ = unconfirmed_fill(network, edge, 8, "confirmed", 0.05)
    one_surface, _ = unconfirmed_fill(network, edge, 8, "confirmed", 0.05, max_spread=0.02)
    assert plain[:, 19:21].all() and not one_surface[:, 19:21].any()   # the mean spans two surfaces


@pytest.mark.parametrize("change, words", [(dict(refine="photo"), "refine='photo'"),
                                           (dict(refine="sweep", sweep=PlaneSweepConfig(window=4)), "window=4"),
                                           (dict(refine="sweep", unconfirmed_confidence=1.5), "unconfirmed_confidence=1.5"),
                                           (dict(refine="sweep", refine_fill_px=-1), "refine_fill_px=-1"),
                                           (dict(refine="sweep", refine_fill_from="prior"), "refine_fill_from='prior'"),
                                           (dict(refine="sweep", refine_fill_min_share=1.0), "refine_fill_min_share=1.0")])
def test_a_bad_refinement_setting_is_named(change, words):
    with pytest.raises(SmapkitError, match=words.replace("(", r"\(")):
        SpaMVS(SpaMVSConfig(device="cpu", **SIZE, **change))


def test_the_spa_prior_carries_the_typed_decoder_features(window, prior):
    """completer=spa declares provides_decoder_features and fills DepthPrior.decoder_features:
    five (1, C_i, H / 2**i, W / 2**i) maps at its working size (96 x 128 here), finest first."""
    import torch

    assert SpaCompleter.provides_decoder_features and SpaMVS.requires_decoder_features
    feats = prior.decoder_features
    assert isinstance(feats, tuple) and len(feats) == 5 and all(isinstance(f, torch.Tensor) for f in feats)
    h, w = feats[0].shape[-2:]
    assert [tuple(f.shape[-2:]) for f in feats] == [(h // 2 ** i, w // 2 ** i) for i in range(5)]
    assert [f.shape[0] for f in feats] == [1] * 5 and [f.shape[1] for f in feats] == [12, 24, 48, 64, 96]
    assert h == SIZE["height"]


def test_mvs_spa_refuses_a_prior_without_decoder_features(window, prior):
    from smapkit.core.types import DepthPrior

    with pytest.raises(SmapkitError, match="0 decoder feature maps.*completer=spa"):
        SpaMVS(SpaMVSConfig(device="cpu", **SIZE)).predict(window, DepthPrior(prior.depth))
