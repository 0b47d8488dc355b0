"""``load_script``: a script of benchmarks/ as a module, for its tests."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_script(name: str):
    """``benchmarks/<name>.py`` as a module; benchmarks/ is on ``sys.path`` only while it loads
    (its modules, ``bench_common`` and its siblings, must not shadow others for the rest of
    the session: a ``profile.py`` there once broke ``cProfile`` in spawned workers)."""
    spec = importlib.util.spec_from_file_location(f"{name}_bench", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return module


@pytest.fixture(name="load_script")
def load_script_fixture():
    """:func:`load_script` for a test."""
    return load_script
