"""The retained heap of the hot loops: glibc keeps the memory a block frees, and gets it back after.

Each check runs in a fresh interpreter (the allocator's state is per process) and reads glibc's own
account of its heap, ``mallinfo2().keepcost`` (the free bytes at the top it could give back).
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt only")

_PROBE = r"""
import ctypes, json, sys
import numpy as np
import stochsynth._allocator as allocator
from stochsynth._threads import blas_threads

class MallInfo2(ctypes.Structure):
    _fields_ = [(k, ctypes.c_size_t) for k in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2

def freed_top(mb=40):
    # blocks of 1 MB (below the mmap threshold set here), freed: what stays at the heap's top
    blocks = [np.ones(2**17) for _ in range(mb)]
    del blocks
    return libc.mallinfo2().keepcost

mode = sys.argv[1]
out = {"outside_before": freed_top()}
context = allocator.retained_heap if mode == "heap" else blas_threads
with context():
    out["inside"] = freed_top()
    with context():
        out["nested"] = freed_top()
    out["after_nested"] = libc.mallinfo2().keepcost
out["outside_after"] = libc.mallinfo2().keepcost
out["after_alloc"] = freed_top(100)
print(json.dumps(out))
"""


def _probe(mode: str) -> dict:
    done = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


@pytest.mark.parametrize("mode", ["heap", "blas_threads"])
def test_freed_memory_stays_inside_the_block_and_goes_back_after_it(mode):
    """40 MB freed inside the block stay at the top of the heap (in a fresh process glibc alone gives
    them back at once), a nested block changes nothing, when the outermost block ends the memory is
    handed back, and afterwards the restored threshold (64 MB) trims 100 MB freed again."""
    out = _probe(mode)
    assert out["outside_before"] < 16 * 2**20, out  # glibc alone trims
    assert out["inside"] >= 36 * 2**20 and out["nested"] >= 36 * 2**20, out
    assert out["after_nested"] >= 36 * 2**20, out  # the outer block still holds it
    assert out["outside_after"] < 2**20, out  # malloc_trim at the end
    assert out["after_alloc"] < 64 * 2**20, out  # the restored threshold trims again (1 GB would keep 100 MB)
