import os
import re
import shutil
from pathlib import Path

import pytest

# Idle OpenMP threads sleep instead of spinning: on a shared, busy machine spinning makes
# every multi-threaded torch op 10-30x slower. Must be set before torch is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="module", autouse=True)
def module_folders_removed(request, tmp_path_factory):
    """The folders a module's fixtures make with ``tmp_path_factory.mktemp`` (named with a
    number, ``tables0``) are removed when the module's tests end, unless one of them failed.
    The suite writes about 3 GB of run folders in all (CI once ran out of disk keeping them);
    pyproject's ``tmp_path_retention_policy`` removes each passing test's ``tmp_path``. The
    unnumbered ``cache`` beside them is shared by modules and stays."""
    base = tmp_path_factory.getbasetemp()
    before, failed = set(base.iterdir()), request.session.testsfailed
    yield
    if request.session.testsfailed == failed:
        for path in set(base.iterdir()) - before:
            if path.is_dir() and re.search(r"\d$", path.name):
                shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` beside the checkout; skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is absent")
    return SHARED_DATA


# ---------------------------------------------------------------- the skip guard
# In strict mode a skipped test whose reason is not on ALLOWED_SKIPS fails the run (exit
# status 1, the skips listed in the summary): in CI a skip is a broken install or a missing
# ../shared, never a pass. Strict when SMAPKIT_STRICT_SKIPS=1, or when CI is set (CI runners
# set CI=true; .ci/run exports it); SMAPKIT_STRICT_SKIPS=0 turns it off. A developer without
# ../shared (not strict by default) still gets the skips.

ALLOWED_SKIPS = [   # full-match regular expressions of skip reasons, each with where and why
    # tests/plugins/fusers/torch_tsdf/test_fuser.py::test_cuda_matches_cpu: the machine has no GPU
    r"no CUDA device",
    # tests/training/test_device.py::test_without_cuda_it_says_so_in_one_line: the machine has a GPU
    r"this machine has CUDA",
]


def strict_skips() -> bool:
    flag = os.environ.get("SMAPKIT_STRICT_SKIPS", "").strip().lower()
    if flag:
        return flag not in ("0", "false", "no")
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def skip_reason(report) -> str:
    """The reason of a skipped test or collector report (without pytest's "Skipped: ")."""
    longrepr = report.longrepr
    text = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
    return text[len("Skipped: "):] if text.startswith("Skipped: ") else text


class SkipGuard:
    def __init__(self) -> None:
        self.refused: list[tuple[str, str]] = []   # (node id, reason) of skips not on the list

    def _seen(self, report) -> None:
        if report.skipped and not hasattr(report, "wasxfail"):
            reason = skip_reason(report)
            if not any(re.fullmatch(allowed, reason) for allowed in ALLOWED_SKIPS):
                self.refused.append((report.nodeid, reason))

    def pytest_runtest_logreport(self, report) -> None:
        self._seen(report)

    def pytest_collectreport(self, report) -> None:   # module-level skips
        self._seen(report)

    def pytest_sessionfinish(self, session) -> None:
        if self.refused and session.exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
            session.exitstatus = pytest.ExitCode.TESTS_FAILED

    def pytest_terminal_summary(self, terminalreporter) -> None:
        if not self.refused:
            return
        terminalreporter.section("skips not on the allow-list (tests/conftest.py ALLOWED_SKIPS)", red=True)
        for nodeid, reason in self.refused:
            terminalreporter.line(f"{nodeid}: {reason}")
        terminalreporter.line(f"{len(self.refused)} skip(s) fail this strict run (CI or SMAPKIT_STRICT_SKIPS=1): "
                              "install the [test] extra and put the shared data at ../shared, or allow-list a "
                              "skip with a comment saying why it is legitimate", red=True)


def pytest_configure(config) -> None:
    if strict_skips():
        config.pluginmanager.register(SkipGuard(), "smapkit-skip-guard")
