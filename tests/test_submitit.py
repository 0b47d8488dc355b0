"""Sweeps beyond one machine: a two-job sweep through hydra/launcher=submitit_local, the code
path of submitit_slurm (the [cluster] extra)."""
import json
import os
import subprocess
import sys

import pytest

import hydra_plugins.hydra_submitit_launcher  # noqa: F401  the [test] extra installs it: missing is an error, not a skip

QUICK = ["tracker=groundtruth", "dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "mvs=planesweep", "mvs.width=64", "mvs.height=48",
         "mvs.max_sources=3", "evaluation.mesh_samples=5000", "pipeline.max_frames=20"]


@pytest.mark.slow   # a launcher beside joblib's (tests/test_cli.py sweeps in the default suite)
def test_two_job_sweep_through_submitit_local(tmp_path, tmp_path_factory):
    env = dict(os.environ, SMAPKIT_CACHE=str(tmp_path_factory.getbasetemp() / "cache"))
    out = subprocess.run([sys.executable, "-m", "smapkit", "-m", "mvs.num_planes=12,16",
                          "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10", *QUICK,
                          f"hydra.sweep.dir={tmp_path / 'sweep'}"], capture_output=True, text=True, env=env,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted((tmp_path / "sweep").glob("*/metrics.json"))
    assert len(runs) == 2
    overrides = sorted((r.parent / ".hydra" / "overrides.yaml").read_text() for r in runs)
    assert "mvs.num_planes=12" in overrides[0] and "mvs.num_planes=16" in overrides[1]
    for r in runs:
        metrics = json.loads(r.read_text())
        assert metrics["frames"] == 20 and metrics["mapped_keyframes"] > 0
    # the jobs ran as submitit jobs: their pickled results and logs are in .submitit/
    assert len(list((tmp_path / "sweep" / ".submitit").glob("*/*_result.pkl"))) == 2
