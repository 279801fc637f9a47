"""A session that cannot be written stops the daemon before the arm moves unrecorded.

The disk is a real 2 MB tmpfs where this machine lets the test mount one (it does as root
here, and in CI), filled so that the session's first files fit and the first event's do not.
Where mounting is not allowed, ENOSPC is injected into the event writer instead (the one
thing mocked), through the same closed loop in-process.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import errno
import json
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import assistd.loop.session_sink
from assistd.cli import app
from assistd.errors import StorageError
from assistd.sim.firmware import Cmd
from assistd.storage import write_image
from tests.loop_helpers import SOLVABLE_FIRST, daemon_argv, run_loop, write_loop_config


@contextlib.contextmanager
def tmpfs(path: Path, size: str = "2m") -> Iterator[Path]:
    path.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def fill(folder: Path, leave_kb: int) -> None:
    """Fill the filesystem of ``folder`` until about ``leave_kb`` KiB are left."""
    stat = os.statvfs(folder)
    free = stat.f_bavail * stat.f_frsize
    (folder / "ballast").write_bytes(b"\0" * max(0, free - leave_kb * 1024))


def with_min_free(config: Path, mb: float, data_dir: Path | None = None) -> Path:
    """The loop config with ``session.min_free_mb`` (and ``data_dir``) set."""
    text = config.read_text()
    start = text.index("data_dir = ")
    end = text.index("\n", start)
    folder = data_dir or Path(text[start:end].split('"')[1])
    config.write_text(f'{text[:start]}data_dir = "{folder}"\nmin_free_mb = {mb}{text[end:]}')
    return config


def test_a_full_tmpfs_stops_the_daemon_before_any_motion(tmp_path: Path) -> None:
    config = with_min_free(write_loop_config(tmp_path, scenario=SOLVABLE_FIRST), 0)
    with tmpfs(tmp_path / "disk") as disk:
        fill(disk, leave_kb=160)  # the session's first files fit, an event's do not
        started = time.monotonic()
        done = subprocess.run(
            daemon_argv(config, disk / "s", "--duration", "120"),
            capture_output=True,
            text=True,
            timeout=180,
        )
        elapsed, ended = time.monotonic() - started, time.time()
        decisions = (disk / "s" / "decisions.jsonl").read_text().splitlines()
    assert done.returncode == 1, done.stderr[-2000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and str(disk / "s" / "events") in last, last
    assert "ENOSPC" in last or "image not written" in last, last
    logs = [json.loads(line) for line in done.stderr.splitlines() if line.startswith("{")]
    failed_at = next(e["timestamp"] for e in logs if e.get("event") == "stage crashed")
    stopped_in = ended - dt.datetime.fromisoformat(failed_at.replace("Z", "+00:00")).timestamp()
    assert stopped_in < 30, f"exited {stopped_in:.1f} s after the failed write"
    assert "primitive start" not in {e.get("event") for e in logs}, "the arm moved"
    assert not [d for d in decisions if '"executing"' in d]
    assert elapsed < 120  # it stopped on its own, long before --duration


def test_injected_enospc_stops_the_loop_and_nothing_moves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def full(folder: Path, *args: object, **kwargs: object) -> Path:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder / "pre.jpg"))

    monkeypatch.setattr(assistd.loop.session_sink, "write_event_dir", full)
    config = write_loop_config(tmp_path, scenario=SOLVABLE_FIRST)
    pipeline, code = asyncio.run(run_loop(config, tmp_path / "s", timeout_s=60))
    assert code == 1
    failure = pipeline.supervisor.failure or ""
    assert "pre.jpg: [ENOSPC] No space left on device" in failure
    assert isinstance(pipeline.supervisor.failure_error, StorageError)
    sent = {f.cmd for f in pipeline.arm.emulator.received()}  # type: ignore[attr-defined]
    assert Cmd.SEND_COORDS not in sent, "a pick or place was sent"
    assert not (tmp_path / "s" / "decisions.jsonl").read_text().strip()
    manifest = json.loads((tmp_path / "s" / "session.json").read_text())
    assert manifest["status"] == "failed" and "ENOSPC" in manifest["failure"]


def test_too_little_free_space_refuses_to_start(tmp_path: Path) -> None:
    with tmpfs(tmp_path / "disk") as disk:
        config = with_min_free(write_loop_config(tmp_path), 50, data_dir=disk)
        result = CliRunner().invoke(app, ["run", "--config", str(config), "--duration", "1"])
    assert result.exit_code == 1
    (line,) = result.stderr.strip().splitlines()[-1:]
    assert "below session.min_free_mb (50 MB)" in line and str(disk) in line


def test_an_image_that_cannot_be_written_is_an_error(tmp_path: Path) -> None:
    image = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(StorageError, match=r"nowhere/post\.png: image not written"):
        write_image(tmp_path / "nowhere" / "post.png", image)
