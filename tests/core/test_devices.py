"""The thread budget of a run (smapkit.core.devices.set_thread_budget): the pools it sizes,
the counts it reports, and one line for a bad value. Process-wide state: restored after."""
import cv2
import pytest
import torch

from smapkit.core.devices import set_thread_budget
from smapkit.core.errors import SmapkitError
from smapkit.core.o3d import open3d


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads(), cv2.getNumThreads(), open3d().utility.get_max_threads()
    yield
    torch.set_num_threads(before[0])
    cv2.setNumThreads(before[1])
    open3d().utility.set_max_threads(0)          # Open3D's default: no limit


def test_the_budget_sizes_each_pool_and_reports_the_effective_counts(restore_threads):
    kept = set_thread_budget()                   # None everywhere: nothing changes
    assert kept["torch"] == torch.get_num_threads() and kept["cpus"] >= 1
    got = set_thread_budget(1, 1, 1)
    assert got == {"torch": 1, "opencv": 1, "open3d": 1, "cpus": kept["cpus"]}
    assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1


def test_a_count_below_one_is_refused_in_one_line(restore_threads):
    with pytest.raises(SmapkitError, match=r"^pipeline.threads.opencv must be at least 1 .*got 0$"):
        set_thread_budget(opencv=0)
