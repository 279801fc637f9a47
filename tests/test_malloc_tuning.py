"""The malloc settings of the render process and eval workers (assistd/malloc_tuning.py), and
the daemon's absence of any, in fresh interpreters: glibc's are per process, so each case runs
in a subprocess of its own."""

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
if sys.argv[1] == "cli":  # what the `assistd` command does before its own work
    from unittest import mock
    from assistd import cli
    with mock.patch.object(cli, "app"), mock.patch.object(sys, "argv", ["assistd", "version"]):
        cli.main()
if sys.argv[2] == "after_a_free":  # glibc's default: this raises its mmap threshold past a frame
    first = np.ones(640 * 480 * 3, np.uint8)
    del first
frames = [np.ones(640 * 480 * 3, np.uint8) for _ in range(40)]
held = libc.mallinfo2()
del frames
print(json.dumps({"applied": applied, "mapped_blocks_held": held.hblks,
                  "heap_mb_held": held.arena / 2**20}))
"""


def probe(mode: str, before: str = "first_frames", **env: str) -> dict[str, object]:
    """Allocate 40 frames in a fresh interpreter (``mode``: tuned, default or the ``assistd``
    command's start; ``before``: first_frames or after_a_free) and count where they live."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE, mode, before],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    result: dict[str, object] = json.loads(out.stdout)
    return result


def test_frames_come_from_the_heap_from_the_first_one() -> None:
    tuned, default = probe("tuned"), probe("default")
    assert tuned["applied"] == {"MALLOC_MMAP_THRESHOLD_": 32 * 2**20, "MALLOC_ARENA_MAX": 2}
    assert isinstance(tuned["heap_mb_held"], float) and tuned["heap_mb_held"] > 35
    assert isinstance(tuned["mapped_blocks_held"], int) and tuned["mapped_blocks_held"] < 10
    # What it changes: by default the 40 frames (35 MB) are mapped, one by one.
    assert isinstance(default["mapped_blocks_held"], int) and default["mapped_blocks_held"] >= 40
    assert isinstance(default["heap_mb_held"], float) and default["heap_mb_held"] < 20


def test_the_daemons_command_leaves_glibc_at_its_defaults() -> None:
    # glibc's defaults, once a frame has been freed: frames from the heap. (A fixed threshold,
    # as the command once set, would keep mapping them.)
    cli = probe("cli", "after_a_free")
    assert isinstance(cli["heap_mb_held"], float) and cli["heap_mb_held"] > 35
    assert isinstance(cli["mapped_blocks_held"], int) and cli["mapped_blocks_held"] < 10


def test_the_users_own_malloc_environment_wins() -> None:
    mine = probe("tuned", MALLOC_ARENA_MAX="4")
    assert mine["applied"] == {"MALLOC_MMAP_THRESHOLD_": 32 * 2**20}
