import os
import sys
import threading
from pathlib import Path

import pytest

from smapkit.core.os_threads import lower_priority, name_this_thread

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread names and niceness are per thread on Linux")


def _in_thread(fn):
    """fn() run in a new thread; returns (its result, the thread's native id)."""
    out = {}

    def body():
        out["result"] = fn()
        out["tid"] = threading.get_native_id()
        out["comm"] = Path(f"/proc/self/task/{out['tid']}/comm").read_text().strip()
        out["nice"] = os.getpriority(os.PRIO_PROCESS, out["tid"])
    t = threading.Thread(target=body)
    t.start()
    t.join()
    return out


@linux
def test_a_thread_named_shows_its_name_to_the_os_cut_to_15_bytes():
    out = _in_thread(lambda: name_this_thread("smapkit-depth-0"))
    assert out["result"] == out["comm"] == "smapkit-depth-0"
    long = _in_thread(lambda: name_this_thread("smapkit-a-very-long-name"))
    assert long["result"] == long["comm"] == "smapkit-a-very-"
    assert Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text().strip() != "smapkit-depth-0"


@linux
def test_lower_priority_changes_only_the_calling_thread():
    before = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    out = _in_thread(lambda: lower_priority(3))
    assert out["nice"] == min(19, before + 3)
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == before
