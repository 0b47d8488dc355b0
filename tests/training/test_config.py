"""The training config: the sparse-point noise is the one SparseNoise, shared with the tracker."""
from __future__ import annotations

import dataclasses

from smapkit.training.config import TrainData, compose_train_config
from smapkit.training.simulation import SparseNoise, noise_of


def test_the_noise_settings_are_sparse_noise_s_in_the_training_and_the_tracker_config():
    from smapkit_plugins.trackers.groundtruth import GroundTruthTrackerConfig

    noise = {f.name: f.default for f in dataclasses.fields(SparseNoise)}
    for config in (TrainData, GroundTruthTrackerConfig):
        assert issubclass(config, SparseNoise)
        assert noise.items() <= {f.name: f.default for f in dataclasses.fields(config)}.items()


def test_noise_overrides_reach_the_simulation_with_the_same_names():
    cfg = compose_train_config(["+model=completion", "data.sigma_d=0.6", "data.num_points=100"])
    assert noise_of(cfg.data) == SparseNoise(num_points=100, sigma_d=0.6)
    assert (cfg.data.tracker, cfg.data.keyframes) == ("groundtruth", "penalty")
