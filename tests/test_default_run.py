"""The README's default run (`python -m smapkit`: tracker=groundtruth, completer=spa and
mvs=spa_checked with the shipped weights, fuser=open3d) end to end on a short small sequence,
held to accuracy bounds."""
import json

from smapkit.mapping.config import compose_config
from smapkit.mapping.runner import run

# the sequence of tests/test_cli.py's runs (same size, length and cache): rendered once
SMALL = ["dataset.width=128", "dataset.height=96", "dataset.duration_s=4", "evaluation.mesh_samples=20000"]


def test_the_default_run_maps_the_room_to_measured_accuracy(tmp_path, tmp_path_factory):
    cfg = compose_config([*SMALL, f"dataset.cache_dir={tmp_path_factory.getbasetemp() / 'cache'}"])
    assert cfg.mvs.refine == "sweep" and cfg.mvs.weights == cfg.completer.weights == "shipped"  # mvs=spa_checked
    run(cfg, tmp_path)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["plugins"] == {"dataset": "synthetic", "tracker": "groundtruth", "keyframes": "penalty",
                                  "completer": "spa", "mvs": "spa", "fuser": "open3d"}
    assert metrics["mapped_keyframes"] >= 10  # measured 14 of 16 keyframes
    assert metrics["trajectory"]["ate_rmse_m"] < 1e-6
    # measured: keyframe depth AbsRel 0.0475 on 34 % of the pixels, fused 0.0424 on 46 %, mesh F 0.478
    # (the prior alone, mvs=prior: AbsRel 0.108, F 0.224)
    depth, fused = metrics["depth"], metrics["depth_fused"]
    assert depth["abs_rel"] < 0.06 and depth["valid_pred_fraction"] > 0.25
    assert fused["abs_rel"] < 0.055 and fused["valid_pred_fraction"] > 0.35
    assert metrics["mesh"]["fscore"] > 0.40 and metrics["mesh"]["reference"] == "dataset ground truth"
