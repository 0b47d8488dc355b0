"""smapkit.core.memory: freed memory kept in the process (checked in a fresh process each)."""
from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

_FAULTS = """
import json, resource, sys
import numpy as np
if sys.argv[1] == "on":
    from smapkit.core.memory import keep_freed_memory
    assert keep_freed_memory() and keep_freed_memory()   # applied, and a second call says so too
np.ones(16 << 20, np.float32)       # a 64 MB block made and freed once
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    np.ones(16 << 20, np.float32)   # the same size again: fresh pages, or the freed ones
print(json.dumps((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5))
"""


def _faults_per_block(setting: str) -> float:
    done = subprocess.run([sys.executable, "-c", _FAULTS, setting], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's allocator")
def test_a_freed_block_serves_the_next_one_without_page_faults():
    off, on = _faults_per_block("off"), _faults_per_block("on")
    assert off >= 32          # glibc maps a block that large afresh: a fault per page (2 MB ones with huge pages)
    assert on <= off / 20     # kept: the next block reuses the freed one's pages
