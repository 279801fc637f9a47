"""The malloc settings the command line makes (assistd/malloc_tuning.py), in fresh interpreters:
glibc's are per process, so each case runs in a subprocess of its own."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc settings")

PROBE = """
import ctypes, json, sys
import numpy as np
from assistd.malloc_tuning import tune_malloc

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
applied = tune_malloc() if sys.argv[1] == "tuned" else {}
# glibc's default: freeing one frame-sized block raises the mmap threshold past it.
first = np.ones(640 * 480 * 3, np.uint8)
del first
frames = [np.ones(640 * 480 * 3, np.uint8) for _ in range(40)]
held = libc.mallinfo2()
del frames
print(json.dumps({"applied": applied, "mapped_blocks_held": held.hblks,
                  "heap_mb_held": held.arena / 2**20}))
"""


def probe(mode: str, **env: str) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, mode],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    result: dict[str, object] = json.loads(out.stdout)
    return result


def test_frame_sized_blocks_are_mapped_not_kept_in_the_heap() -> None:
    tuned, default = probe("tuned"), probe("default")
    assert tuned["applied"] == {"MALLOC_MMAP_THRESHOLD_": 262144, "MALLOC_ARENA_MAX": 2}
    assert isinstance(tuned["mapped_blocks_held"], int) and tuned["mapped_blocks_held"] >= 40
    assert isinstance(tuned["heap_mb_held"], float) and tuned["heap_mb_held"] < 20
    # What it changes: by default the 40 frames (35 MB) sit in the heap.
    assert isinstance(default["heap_mb_held"], float) and default["heap_mb_held"] > 35
    assert isinstance(default["mapped_blocks_held"], int) and default["mapped_blocks_held"] < 10


def test_the_users_own_malloc_environment_wins() -> None:
    mine = probe("tuned", MALLOC_ARENA_MAX="4")
    assert mine["applied"] == {"MALLOC_MMAP_THRESHOLD_": 262144}
