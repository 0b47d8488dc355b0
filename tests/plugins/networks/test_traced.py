"""Frozen traces of the networks (``jit=true``): the same depth as the network, on inputs other
than the ones traced."""
from __future__ import annotations

import numpy as np
import torch

from smapkit.core.geometry import sparse_depth_map
from smapkit_plugins.networks.blocks import folded_for_inference
from smapkit_plugins.networks.completion import CompletionNet, CompletionOutput
from smapkit_plugins.networks.mvs import MVSNet, MVSOutput
from smapkit_plugins.networks.plugins import SpaCompleter, SpaCompleterConfig, SpaMVS, SpaMVSConfig
from smapkit_plugins.networks.traced import TracedForInference

from .conftest import SMALL_COMPLETION, small_mvs


def _scaled(batch: dict, scale: float) -> dict:
    """The batch's scene ``scale`` times larger (poses and sparse depth), other depths in the net."""
    poses = batch["world_T_cam"].clone()
    poses[..., :3, 3] *= scale
    return {**batch, "world_T_cam": poses, "sparse": batch["sparse"] * scale}


def test_a_trace_gives_the_networks_depth_on_scenes_of_other_scales(batch):
    torch.manual_seed(0)
    completion = folded_for_inference(CompletionNet(SMALL_COMPLETION))
    mvs = folded_for_inference(MVSNet(small_mvs(volume="prior", fuse="decoder", prior_residual=True,
                                                fine_hypotheses=4, fine_stride=1, fine_residual=True,
                                                prior_feature_channels=completion.feature_channels)))
    traced_completion, traced_mvs = TracedForInference(completion), TracedForInference(mvs)
    with torch.no_grad():
        for i, scale in enumerate([1.0, 1.0, 3.0, 0.4]):
            b = _scaled(batch, scale)
            prior = completion(b["images"][:, 0], b["sparse"])
            traced_prior = traced_completion(b["images"][:, 0], b["sparse"])
            assert isinstance(traced_prior, CompletionOutput) and len(traced_prior.features) == 5
            args = (b["images"], b["K"], b["world_T_cam"], prior.depth_b1hw, prior.features)
            eager, traced = mvs(*args), traced_mvs(*args)
            assert isinstance(traced, MVSOutput) and len(traced.depths) == len(eager.depths) == 5
            # a signature seen once runs eagerly; the second call traces it
            assert traced_mvs.traces == traced_completion.traces == (0 if i == 0 else 1)
            assert traced_mvs.eager_calls == traced_completion.eager_calls == 1
            torch.testing.assert_close(traced_prior.depth_b1hw, prior.depth_b1hw, rtol=1e-4, atol=1e-5)
            for e, t in zip(eager.depths, traced.depths):
                torch.testing.assert_close(t, e, rtol=1e-4, atol=1e-5)
            # the depth follows the scene's scale, so a trace that froze a depth range would fail here
            assert abs(float(eager.depth_b1hw.median() / prior.depth_b1hw.median()) - 1) < 0.5


def test_past_the_limit_a_new_input_shape_runs_eagerly(batch):
    torch.manual_seed(0)
    mvs = folded_for_inference(MVSNet(small_mvs()))
    traced = TracedForInference(mvs, max_traces=1)
    images, K, poses = batch["images"], batch["K"], batch["world_T_cam"]
    with torch.no_grad():
        for _ in range(2):
            traced(images, K, poses)
        assert traced.traces == 1
        for _ in range(2):      # fewer sources: a new signature, past the limit, runs eagerly
            out = traced(images[:, :3], K, poses[:, :3])
        assert traced.traces == 1
        torch.testing.assert_close(out.depth_b1hw, mvs(images[:, :3], K, poses[:, :3]).depth_b1hw)


def test_the_plugins_traced_depth_is_their_eager_depth(window):
    ref = window.reference
    sparse = sparse_depth_map(ref.observations, ref.camera)
    depths = {}
    for jit in (False, True):
        completer = SpaCompleter(SpaCompleterConfig(device="cpu", height=96, jit=jit))
        mvs = SpaMVS(SpaMVSConfig(device="cpu", height=96, jit=jit, max_sources=len(window.sources)))
        for _ in range(2):      # the second call runs the trace
            prior = completer.complete(ref.image, sparse, ref.camera)
            depths[jit] = mvs.predict(window, prior).depth
        assert isinstance(mvs.fast, TracedForInference) == jit
    assert (mvs.fast.traces, completer.fast.traces) == (1, 1)
    np.testing.assert_allclose(depths[True], depths[False], rtol=1e-4, atol=1e-5)
    # prepared for the camera before the run: the first call already runs the trace made then
    completer = SpaCompleter(SpaCompleterConfig(device="cpu", height=96))
    mvs = SpaMVS(SpaMVSConfig(device="cpu", height=96, max_sources=len(window.sources)))
    completer.prepare(ref.camera)
    mvs.prepare(ref.camera)
    assert (mvs.fast.traces, completer.fast.traces) == (1, 1)
    first = mvs.predict(window, completer.complete(ref.image, sparse, ref.camera)).depth
    assert (mvs.fast.eager_calls, completer.fast.eager_calls) == (0, 0)   # they matched the prepared traces
    np.testing.assert_allclose(first, depths[False], rtol=1e-4, atol=1e-5)
