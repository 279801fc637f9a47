"""``assistd bench startup``: ``assistd run`` started as systemd starts it, with a real
NOTIFY_SOCKET, on the simulator and on a recording (the real pyrealsense2), to READY=1.

The seconds are the bench's to report, not asserted; what is checked is that READY=1 came,
after the marks on the way, in order, and that the daemon was stopped again."""

from __future__ import annotations

from pathlib import Path

from assistd.bench.startup import bench_startup
from assistd.cli.bench import format_startup

REPO = Path(__file__).resolve().parents[1]


def test_both_start_ups_reach_ready_after_their_marks(tmp_path: Path) -> None:
    result = bench_startup(REPO / "configs" / "sim.toml", runs=1, out=tmp_path)
    sim, recording = result["sim"]["median"], result["recording"]["median"]
    assert 0 < sim["built"] <= sim["camera"] <= sim["ready_s"]
    assert sim["camera"] <= sim["arm"] <= sim["ready_s"]  # the arm's bring-up gates READY
    assert "arm" not in recording and 0 < recording["camera"] <= recording["ready_s"]
    # Each daemon was stopped and closed its session.
    for name in ("sim-0", "recording-0"):
        assert '"status": "completed"' in (tmp_path / name / "session" / "session.json").read_text()
    assert "READY=1 after" in format_startup(result)
    # The operator's commands ran to their own exit (status: no daemon there) and were timed.
    assert set(result["commands"]) == {"version", "status", "check-config"}
    assert all(0 < c["best_s"] <= c["median_s"] for c in result["commands"].values())
    assert "commands (process start to exit, median): version " in format_startup(result)
