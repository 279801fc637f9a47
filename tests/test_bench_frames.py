"""``assistd bench frames`` on a real recording: the simulator's demo exported to a .db3 and
played back by the real pyrealsense2, alone and through the daemon's replay pipeline.

The figures themselves are CPU times and are not asserted (speed is the bench's to report,
not a test's); what is checked is that each run saw every recorded frame, that "ours" is the
daemon's CPU less the SDK's (of the whole process, and by thread with the SDK's playback left
out), that the threads' kernel clocks add up to the process's, and that the monitor was timed
on every frame.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from assistd.bench.frames import bench_frames
from assistd.cli import app
from assistd.cli.bench import format_frames
from assistd.sim.export import export_scenario


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "demo.db3"
    export_scenario("demo", path, seconds=1.5)
    return path


async def test_each_run_sees_every_frame_and_ours_is_the_difference_at_one_pace(
    recording: Path,
) -> None:
    result = await bench_frames(recording, runs=2)
    for key in ("max_speed", "real_time"):
        pace = result[key]
        assert len(pace["runs"]) == 2
        for pair in pace["runs"]:
            sdk, run = pair["sdk_alone"], pair["daemon"]
            assert sdk["frames"] == run["frames"] == 45
            assert run["exit_code"] == 0 and run["dropped"] == 0
            assert run["ours_ms_per_frame"] == pytest.approx(
                run["cpu_ms_per_frame"] - sdk["cpu_ms_per_frame"], abs=0.002
            )
            assert run["ours_by_thread_ms_per_frame"] == pytest.approx(
                run["own_threads_ms_per_frame"] - sdk["own_threads_ms_per_frame"], abs=0.002
            )
            for figures in (sdk, run):  # the threads' clocks add up to the process's
                by_kind = figures["threads_cpu_s"]
                slack = 0.1 + 0.1 * figures["cpu_s"]
                assert sum(by_kind.values()) == pytest.approx(figures["cpu_s"], abs=slack)
                assert by_kind["native_started"] > 0.1 * figures["cpu_s"]  # the SDK's playback
                own = by_kind["python"] + by_kind["native_pool"]
                assert figures["own_threads_ms_per_frame"] == pytest.approx(
                    1000 * own / figures["frames"], abs=0.002
                )
            assert run["monitor_cpu_ms"]["mean"] > 0
            # Frames come from the source's pool: a few buffers, not one per frame.
            assert 1 <= sdk["buffers_allocated"] <= 3
            assert 1 <= run["buffers_allocated"] < 45
        ours = sorted(p["daemon"]["ours_ms_per_frame"] for p in pace["runs"])
        assert pace["ours_ms_per_frame"] == pytest.approx(sum(ours) / 2, abs=0.002)
    # Real time is paced at the recorded 30 FPS, the SDK alone as the daemon.
    for pair in result["real_time"]["runs"]:
        assert pair["sdk_alone"]["wall_s"] >= 45 / 30 * 0.9
        assert pair["daemon"]["wall_s"] >= 45 / 30 * 0.9
    assert result["recording"] == str(recording)
    text = format_frames(result)
    assert "SDK alone" in text and "ours" in text and "target ≤ 2.0 ms" in text
    assert "ours by thread (the SDK's playback left out)" in text


def test_a_missing_recording_is_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["bench", "frames", str(tmp_path / "none.db3")])
    assert result.exit_code == 2
    assert result.output.strip().splitlines()[-1] == (
        f"error: {tmp_path / 'none.db3'}: no such recording"
    )
