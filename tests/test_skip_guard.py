"""The skip guard of tests/conftest.py: in strict mode (CI, or SMAPKIT_STRICT_SKIPS=1) a skip
whose reason is not on the allow-list fails the run; the allow-listed CUDA skip does not. Each
case runs a tiny test file under a copy of the real conftest.py (pytester, in process)."""
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = (Path(__file__).parent / "conftest.py").read_text()

TESTS = """
import pytest

def test_runs():
    assert True

@pytest.mark.skipif(True, reason="{reason}")
def test_skipped():
    pass
"""


@pytest.fixture
def guarded(pytester, monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    monkeypatch.delenv("SMAPKIT_STRICT_SKIPS", raising=False)
    monkeypatch.setenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", "1")   # the inner runs need no plugin (faster)
    pytester.makeconftest(CONFTEST)
    return pytester


def _strict_run_with_one_skip(guarded, monkeypatch, reason: str):
    """Run a passing test and a test skipped for ``reason`` in strict mode."""
    guarded.makepyfile(TESTS.format(reason=reason))
    monkeypatch.setenv("SMAPKIT_STRICT_SKIPS", "1")
    result = guarded.runpytest()
    result.assert_outcomes(passed=1, skipped=1)
    return result


def test_a_skip_off_the_list_fails_a_strict_run(guarded, monkeypatch):
    result = _strict_run_with_one_skip(guarded, monkeypatch, "rosbags is not installed")
    assert result.ret == pytest.ExitCode.TESTS_FAILED
    result.stdout.fnmatch_lines(["*skips not on the allow-list*", "*::test_skipped: rosbags is not installed",
                                 "1 skip(s) fail this strict run*"])


def test_ci_is_strict_and_a_local_run_is_not(guarded, monkeypatch):
    guarded.makepyfile(TESTS.format(reason="../shared/data is absent"))
    assert guarded.runpytest().ret == pytest.ExitCode.OK           # a developer without ../shared
    monkeypatch.setenv("CI", "true")
    assert guarded.runpytest().ret == pytest.ExitCode.TESTS_FAILED
    monkeypatch.setenv("SMAPKIT_STRICT_SKIPS", "0")                 # the explicit opt-out wins
    assert guarded.runpytest().ret == pytest.ExitCode.OK


def test_a_module_level_importorskip_fails_a_strict_run(guarded, monkeypatch):
    guarded.makepyfile('import pytest\npytest.importorskip("no_such_module_smapkit")\n\ndef test_x():\n    pass\n')
    monkeypatch.setenv("SMAPKIT_STRICT_SKIPS", "1")
    result = guarded.runpytest()
    assert result.ret == pytest.ExitCode.TESTS_FAILED
    result.stdout.fnmatch_lines(["*could not import 'no_such_module_smapkit'*"])


def test_the_allow_listed_cuda_skip_passes_a_strict_run(guarded, monkeypatch):
    result = _strict_run_with_one_skip(guarded, monkeypatch, "no CUDA device")
    assert result.ret == pytest.ExitCode.OK
    assert "skips not on the allow-list" not in result.stdout.str()
