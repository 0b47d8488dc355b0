"""Shared network blocks: BatchNorm folding for inference, unit channel vectors."""
import torch
import torch.nn as nn

from smapkit_plugins.networks.blocks import folded_for_inference, unit_channels
from smapkit_plugins.networks.completion import CompletionNet
from smapkit_plugins.networks.mvs import MVSNet, MVSNetConfig


def _randomise_batchnorm(module: nn.Module) -> None:
    g = torch.Generator().manual_seed(0)
    for m in module.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=g) - 0.5)
            m.running_var.copy_(0.5 + torch.rand(m.num_features, generator=g))
            m.weight.data.copy_(0.5 + torch.rand(m.num_features, generator=g))
            m.bias.data.copy_(torch.rand(m.num_features, generator=g) - 0.5)


def test_folding_keeps_the_outputs_and_leaves_the_original_alone():
    torch.manual_seed(0)
    completion = CompletionNet().eval()
    mvs = MVSNet(MVSNetConfig(volume="prior", fuse="decoder", prior_residual=True,
                              prior_feature_channels=completion.feature_channels)).eval()
    for net in (completion, mvs):
        _randomise_batchnorm(net)
    h, w, views = 64, 96, 3
    image, sparse = torch.rand(1, 3, h, w), torch.zeros(1, 1, h, w)
    sparse[..., ::8, ::8] = 2.0
    images = torch.rand(1, views, 3, h, w)
    K = torch.eye(4)[None]
    K[0, 0, 0] = K[0, 1, 1] = 0.6 * w
    K[0, 0, 2], K[0, 1, 2] = (w - 1) / 2, (h - 1) / 2
    poses = torch.eye(4).repeat(1, views, 1, 1)
    poses[0, :, 0, 3] = torch.linspace(0, 0.3, views)

    def depth(c, m):
        with torch.no_grad():
            prior = c(image, sparse)
            return prior.depth_b1hw, m(images, K, poses, prior.depth_b1hw, list(prior.features)).depth_b1hw

    keys = set(mvs.state_dict())
    fast_c, fast_m = folded_for_inference(completion), folded_for_inference(mvs)
    for (a, b) in zip(depth(completion, mvs), depth(fast_c, fast_m)):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5), float((a - b).abs().max())
    assert not any(isinstance(m, nn.BatchNorm2d) for net in (fast_c, fast_m) for m in net.modules())
    assert set(mvs.state_dict()) == keys and any(isinstance(m, nn.BatchNorm2d) for m in mvs.modules())


def test_unit_channels_is_normalize_over_channels():
    x = torch.randn(3, 8, 5, 7)
    x[0, :, 1, 2] = 0.0                      # a zero vector stays zero, as F.normalize leaves it
    got = unit_channels(x)
    assert torch.allclose(got, torch.nn.functional.normalize(x, dim=1), atol=1e-6)
    assert torch.equal(got[0, :, 1, 2], torch.zeros(8))
    norms = got.square().sum(1)
    assert torch.allclose(norms[norms > 0], torch.ones_like(norms[norms > 0]), atol=1e-5)
