"""`lzbench.timing.keep_freed_memory`: after it, a frame's freed megabytes are reused without new pages."""

from __future__ import annotations

import subprocess
import sys

import pytest

SCRIPT = r"""
import resource, sys
import numpy as np
from lzbench.timing import keep_freed_memory
print(keep_freed_memory())
def frame(mb):  # one frame's arrays: allocated, written (first touch), freed
    a = np.empty(mb << 20, np.uint8)
    a.fill(1)
    del a
for mb in (3, 9, 5, 7):  # warm-up: the heap grows to the largest frame once
    frame(mb)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    for mb in (3, 9, 5, 7):
        frame(mb)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_frames_are_reused_without_page_faults():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True)
    status, faults = out.stdout.split("\n")[:2]
    if not status.startswith("kept"):
        pytest.skip(f"allocator not adjustable here: {status}")
    pages = 5 * (3 + 9 + 5 + 7) * 256  # 4 KiB pages written after the warm-up
    # glibc's defaults give about 1.7 % here (512 of 30,720); kept memory gives none
    assert int(faults) < 0.005 * pages, f"{faults} page faults for {pages} pages written"


def test_switched_off_by_the_environment(monkeypatch):
    from lzbench.timing import KEEP_MEMORY_ENV, keep_freed_memory

    monkeypatch.setenv(KEEP_MEMORY_ENV, "0")
    assert keep_freed_memory().startswith("glibc defaults")
