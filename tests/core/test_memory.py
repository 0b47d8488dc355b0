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
setting, sizes = sys.argv[1], [int(s) << 18 for s in sys.argv[2].split(",")]   # MB -> float32 elements
if setting != "off":
    from smapkit.core.memory import keep_freed_memory
    assert keep_freed_memory(setting == "large") and keep_freed_memory(setting == "large")   # applied; a second call says so
def step():
    blocks = [np.ones(n, np.float32) for n in sizes]   # live together, then freed, as a forward's tensors
    del blocks
step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    step()
print(json.dumps((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5))
"""


def _faults_per_step(setting: str, sizes_mb: str) -> float:
    done = subprocess.run([sys.executable, "-c", _FAULTS, setting, sizes_mb], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


glibc = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                           reason="glibc's allocator")


@glibc
def test_freed_blocks_serve_the_next_ones_without_page_faults():
    off, kept = _faults_per_step("off", "20,20,12"), _faults_per_step("default", "20,20,12")
    assert off >= 32            # glibc trims the freed 52 MB off its heap's top: they fault in again each step
    assert kept <= off / 20     # kept: the next step reuses the freed blocks' pages


@glibc
def test_blocks_beyond_32_mb_are_kept_only_with_large_blocks():
    assert _faults_per_step("default", "64") >= 32    # above the mmap threshold: mapped afresh each time
    assert _faults_per_step("large", "64") <= 2       # nothing mapped: the freed block serves the next one
