"""The plugin template under examples/ installs as a user would, is listed and selectable,
and passes smapkit's shared suite."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "examples" / "smapkit-plugin-template"
TINY = ["tracker=groundtruth", "dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "evaluation.mesh_samples=5000",
        "pipeline.max_frames=20"]


@pytest.fixture(scope="module")
def template_env(tmp_path_factory):
    """The environment of a user who ran `pip install -e examples/smapkit-plugin-template`
    (installed into its own folder here, so the test leaves the interpreter as it was)."""
    site = tmp_path_factory.mktemp("template_site")
    out = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                          "--target", str(site), str(TEMPLATE)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    env = dict(os.environ, SMAPKIT_CACHE=str(tmp_path_factory.getbasetemp() / "cache"))
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
    return env


def smapkit(*args, env):
    return subprocess.run([sys.executable, "-m", "smapkit", *args], capture_output=True, text=True, env=env,
                          timeout=900)


def test_listed_in_plugins_and_hydra_options(template_env):
    listing = smapkit("--plugins", env=template_env)
    assert listing.returncode == 0 and "prior_smooth" in listing.stdout
    help_text = smapkit("--help", env=template_env).stdout
    mvs_line = next(line for line in help_text.splitlines() if line.startswith("mvs:"))
    assert "prior_smooth" in mvs_line and "planesweep" in mvs_line


def test_selected_with_plus_mvs(template_env, tmp_path):
    out = smapkit("+mvs=prior_smooth", "mvs.sigma_px=3", *TINY, f"hydra.run.dir={tmp_path / 'run'}",
                  env=template_env)
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["plugins"]["mvs"] == "prior_smooth" and metrics["mapped_keyframes"] > 0
    assert 0 < metrics["depth"]["abs_rel"] < 0.13, metrics["depth"]   # measured 0.098 on this sequence; limit 0.13


def test_the_template_passes_its_shared_suite(template_env):
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(TEMPLATE / "tests")],
                         capture_output=True, text=True, env=template_env, timeout=900, cwd=TEMPLATE)
    assert out.returncode == 0, out.stdout[-3000:]
    assert "2 passed" in out.stdout
