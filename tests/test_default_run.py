"""The README's default (`python -m smapkit`: tracker=gtsam_vio, completer=spa and
mvs=spa_checked with the shipped weights, fuser=open3d) as composed, and its oracle
(`python -m smapkit +experiment=oracle`: the same with tracker=groundtruth) end to end on a
short small sequence, held to accuracy bounds. The default's own run is too long for a test
(gtsam_vio needs about 4 s of motion to start and refines its history 3 s later);
tests/test_cli.py runs gtsam_vio end to end."""
import json

from omegaconf import OmegaConf

from smapkit.core.registry import default_registry
from smapkit.mapping.config import compose_config
from smapkit.mapping.runner import run

# the sequence of tests/test_cli.py's runs (same size, length and cache): rendered once
SMALL = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=4", "evaluation.mesh_samples=20000"]


def _choice(cfg, group: str) -> str:
    """The plugin a composed config picked for ``group``."""
    return default_registry().spec_for_config(group, OmegaConf.get_type(cfg[group])).name


def test_the_bare_default_is_the_vio_system_and_the_oracle_preset_tracks_ground_truth():
    cfg = compose_config([])
    assert {g: _choice(cfg, g) for g in ("dataset", "tracker", "keyframes", "completer", "mvs", "fuser")} == \
        {"dataset": "synthetic", "tracker": "gtsam_vio", "keyframes": "penalty", "completer": "spa", "mvs": "spa",
         "fuser": "open3d"}
    assert cfg.mvs.refine == "sweep" and cfg.mvs.weights == cfg.completer.weights == "shipped"  # mvs=spa_checked
    oracle = compose_config(["+experiment=oracle"])
    assert _choice(oracle, "tracker") == "groundtruth"
    assert OmegaConf.to_container(oracle.mvs) == OmegaConf.to_container(cfg.mvs)          # only the tracker differs
    assert OmegaConf.to_container(oracle.completer) == OmegaConf.to_container(cfg.completer)


def test_the_oracle_run_maps_the_room_to_measured_accuracy(tmp_path, tmp_path_factory):
    cfg = compose_config(["+experiment=oracle", *SMALL, f"dataset.cache_dir={tmp_path_factory.getbasetemp() / 'cache'}"])
    assert cfg.mvs.refine == "sweep" and cfg.mvs.weights == cfg.completer.weights == "shipped"  # mvs=spa_checked
    run(cfg, tmp_path)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["plugins"] == {"dataset": "synthetic", "tracker": "groundtruth", "keyframes": "penalty",
                                  "completer": "spa", "mvs": "spa", "fuser": "open3d"}
    assert metrics["mapped_keyframes"] >= 10  # measured 14 of 16 keyframes
    assert metrics["trajectory"]["ate_rmse_m"] < 1e-6
    # measured (the check's holes filled, mvs.refine_fill_px=8): keyframe depth AbsRel 0.064 on 70 % of the
    # pixels, fused 0.060 on 80 %, mesh F 0.462; without the fill 0.057 on 38 %, 0.048 on 39 %, F 0.436
    # (the prior alone, mvs=prior: AbsRel 0.108, F 0.224)
    depth, fused = metrics["depth"], metrics["depth_fused"]
    assert depth["abs_rel"] < 0.075 and depth["valid_pred_fraction"] > 0.5
    assert fused["abs_rel"] < 0.07 and fused["valid_pred_fraction"] > 0.6
    assert metrics["mesh"]["fscore"] > 0.42 and metrics["mesh"]["reference"] == "dataset ground truth"
