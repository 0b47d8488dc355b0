"""smapkit as a package: the wheel carries its configs and runs from any folder."""
import json
import os
import site
import subprocess
import sys
import sysconfig
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the tiny run of the wheel test (20 frames at 128x96 with ground-truth poses, a 64x48 plane sweep)
QUICK = ["tracker=groundtruth", "dataset.width=128", "dataset.height=96", "dataset.duration_s=2", "mvs=planesweep", "mvs.width=64",
         "mvs.height=48", "mvs.num_planes=16", "mvs.max_sources=3", "evaluation.mesh_samples=5000", "pipeline.max_frames=20"]


def _tracked(paths: list[Path]) -> set[Path]:
    """Those of ``paths`` that git tracks (all of them outside a git checkout)."""
    try:
        out = subprocess.run(["git", "ls-files", "--", *map(str, paths)], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return set(paths)
    if out.returncode != 0:
        return set(paths)
    return {ROOT / line for line in out.stdout.splitlines()}


def test_every_package_folder_is_listed_in_pyproject():
    """A subpackage missing from [tool.setuptools] packages works editable but not from a wheel."""
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(setup["packages"])
    inits = _tracked(sorted([*(ROOT / "smapkit").rglob("__init__.py"), *(ROOT / "plugins").rglob("__init__.py")]))
    for name, folder in setup["package-dir"].items():
        for init in inits:
            rel = init.parent.relative_to(ROOT)
            if rel.parts[0] == folder:
                package = ".".join((name, *rel.parts[1:]))
                assert package in listed, f"{package} ({rel}) is not in pyproject's [tool.setuptools] packages"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                            "-w", str(out), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    (path,) = out.glob("smapkit-*.whl")
    return path


def test_wheel_ships_every_config(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    configs = sorted(p.relative_to(ROOT / "conf") for p in _tracked(sorted((ROOT / "conf").rglob("*.yaml"))))
    assert configs, "conf/ holds no YAML"
    for rel in configs:
        assert f"smapkit_conf/{rel.as_posix()}" in names, f"conf/{rel} is not in the wheel"


def _site_folders() -> list[str]:
    """Where the running interpreter's packages are: its site-packages (a venv's, a conda env's
    or the system's) and the user site when it is on (``pip install --user``)."""
    paths = sysconfig.get_paths()
    folders = [*site.getsitepackages(), paths["purelib"], paths["platlib"],
               *([site.getusersitepackages()] if site.ENABLE_USER_SITE else [])]
    return [f for f in dict.fromkeys(folders) if Path(f).is_dir()]


@pytest.fixture(scope="module")
def wheel_env(wheel, tmp_path_factory) -> Path:
    """A fresh virtual environment with the wheel installed; its dependencies are the running
    interpreter's, so nothing is downloaded. Not ``system_site_packages``: that is the base
    interpreter's, which inside a venv lacks them. A .pth file puts the running interpreter's
    site folders after the venv's own, so the wheel's smapkit comes first; the .pth files in
    those folders are not run, the editable install's finder among them."""
    env_dir = tmp_path_factory.mktemp("venv")
    venv.EnvBuilder(system_site_packages=False, with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                              "--no-deps", "--ignore-installed", str(wheel)], capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr[-3000:]
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, timeout=60, check=True).stdout.strip()
    (Path(purelib) / "running_interpreter_packages.pth").write_text("\n".join(_site_folders()) + "\n")
    return python


def test_wheel_install_runs_from_another_folder(wheel_env, tmp_path, tmp_path_factory):
    env = dict(os.environ, SMAPKIT_CACHE=str(tmp_path_factory.getbasetemp() / "cache"))
    env.pop("PYTHONPATH", None)
    where = subprocess.run([str(wheel_env), "-c", "import smapkit, smapkit.mapping.config as c; print(smapkit.__file__); "
                            "print(c.CONF_DIR)"], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert where.returncode == 0, where.stderr[-3000:]
    module_file, conf_dir = where.stdout.split()
    venv_root = str(wheel_env.parent.parent)
    assert module_file.startswith(venv_root) and conf_dir.startswith(venv_root)  # not the checkout
    assert (Path(conf_dir) / "smapkit.yaml").is_file()

    listing = subprocess.run([str(wheel_env), "-m", "smapkit", "--plugins"], capture_output=True, text=True,
                             cwd=tmp_path, env=env, timeout=300)
    assert listing.returncode == 0 and "planesweep" in listing.stdout, listing.stderr[-2000:]
    out = subprocess.run([str(wheel_env), "-m", "smapkit", *QUICK], capture_output=True, text=True,
                         cwd=tmp_path, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    (metrics_file,) = (tmp_path / "outputs").glob("*/*/metrics.json")  # hydra.run.dir under the cwd
    metrics = json.loads(metrics_file.read_text())
    assert metrics["frames"] == 20 and metrics["mapped_keyframes"] > 0
    assert (metrics_file.parent / "mesh.glb").is_file()


def test_user_config_folder_through_hydra_searchpath(tmp_path, tmp_path_factory):
    """A user's own preset folder, added with hydra.searchpath, is a valid choice."""
    user = tmp_path / "my_conf" / "mvs"
    user.mkdir(parents=True)
    (user / "coarse.yaml").write_text("defaults:\n  - planesweep\n  - _self_\nnum_planes: 12\n")
    from smapkit.mapping.config import compose_config

    search = f"hydra.searchpath=[file://{tmp_path / 'my_conf'}]"
    cfg = compose_config(["mvs=coarse", search])
    assert cfg.mvs.num_planes == 12 and cfg.mvs.width == 256
    out = subprocess.run([sys.executable, "-m", "smapkit", "mvs=coarse", search, "--cfg", "job"], capture_output=True,
                         text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "num_planes: 12" in out.stdout
