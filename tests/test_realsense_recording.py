"""The RealSense source over real recordings: written with rs.software_device + rs.recorder,
played back through a real rs.pipeline, and compared frame by frame with what was written."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from structlog.testing import capture_logs

from assistd.config import Backoff, RealSenseCamera, RecordingCamera
from assistd.errors import CameraError, EndOfStream, RecordingError, SourceError
from assistd.sources import rs_live, rs_playback
from assistd.sources.realsense import RealSenseSource
from assistd.sources.rs_live import record_live
from assistd.sources.rs_sdk import rs
from assistd.sources.rs_writer import write_recording
from assistd.types import Frame
from tests.rs_helpers import (
    DEPTH_SCALE,
    assert_same_frames,
    intrinsics,
    make_frames,
    read_all,
    write_color_only,
)

FPS = 30
COUNT = 48  # more than the SDK's pool of ~32 framesets: holding them all must not stall
RECORDED_S = (COUNT - 1) / FPS


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    return make_frames(COUNT, 160, 120, fps=FPS, seed=7)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory, frames: list[Frame]) -> Path:
    path = tmp_path_factory.mktemp("rec") / "known.db3"
    write_recording(path, frames, FPS)
    return path


def source_for(path: Path, real_time: bool = False, timeout_s: float = 2.0) -> RealSenseSource:
    return RealSenseSource(
        RecordingCamera(path=path, real_time=real_time, frame_timeout_s=timeout_s)
    )


# --- exact round trips ---------------------------------------------------------------------


async def test_unpaced_playback_returns_exactly_the_written_frames(
    recording: Path, frames: list[Frame]
) -> None:
    source = source_for(recording, real_time=False)
    assert str(source) == "Recording(known.db3)"
    t0 = time.monotonic()
    got = await read_all(source)
    elapsed = time.monotonic() - t0
    assert_same_frames(got, frames)
    assert got[0].depth_scale == DEPTH_SCALE and got[0].intrinsics == intrinsics(160, 120)
    # As fast as the consumer reads: far quicker than the 1.6 s the recording lasts.
    assert elapsed < RECORDED_S / 3, f"unpaced read took {elapsed:.2f} s"
    # Timestamps are the recording's own clock, so the monitor times a replay the same at
    # any speed.
    assert [f.timestamp for f in got] == [f.device_time_ms / 1000.0 for f in got]


async def test_paced_playback_takes_the_recorded_duration(
    recording: Path, frames: list[Frame]
) -> None:
    source = source_for(recording, real_time=True)
    await source.start()
    got: list[Frame] = []
    arrivals: list[float] = []
    try:
        while True:
            try:
                got.append(await asyncio.wait_for(source.read(), timeout=10))
            except EndOfStream:
                break
            arrivals.append(time.monotonic())
    finally:
        await source.stop()
    assert_same_frames(got, frames)
    spread = arrivals[-1] - arrivals[0]
    assert spread == pytest.approx(RECORDED_S, abs=0.1), f"paced {COUNT} frames in {spread:.2f} s"
    # Every frame arrives when its recorded time comes round: no burst, no drift. (Typically
    # within 2 ms; a loaded machine makes the odd frame late, which the next one recovers.)
    off = np.array(
        [
            (at - arrivals[0]) - (f.device_time_ms - got[0].device_time_ms) / 1000
            for at, f in zip(arrivals, got, strict=True)
        ]
    )
    assert np.median(np.abs(off)) < 0.01 and np.abs(off).max() < 0.25, off.round(3)


async def test_frames_are_owned_copies_and_holding_them_does_not_stall(recording: Path) -> None:
    got = await read_all(source_for(recording))  # keeps all 48 alive while reading
    assert len(got) == COUNT
    for frame in got:
        for array in (frame.color, frame.depth):
            # numpy's own memory (assistd's frame pool), not a buffer of the SDK's
            assert isinstance(memory_owner(array), np.ndarray) and array.flags.c_contiguous
    owners = {id(memory_owner(frame.color)) for frame in got}
    assert len(owners) == COUNT  # a held frame's buffer is never handed out again
    assert not np.shares_memory(got[0].color, got[1].color)


async def test_a_frame_dropped_gives_its_buffers_back_to_the_pool(
    recording: Path, frames: list[Frame]
) -> None:
    source = source_for(recording)
    await source.start()
    try:
        got = []
        for _ in range(COUNT):
            frame = await source.read()
            got.append((frame.color.sum(), frame.depth.sum()))
            del frame
    finally:
        await source.stop()
    assert got == [(f.color.sum(), f.depth.sum()) for f in frames]  # each filled as written
    stats = source.frame_pool.stats()
    assert sorted(stats) == ["120x160 uint16", "120x160x3 uint8"]
    assert all(s.taken == COUNT and s.allocated <= 2 for s in stats.values()), stats


def memory_owner(array: np.ndarray) -> object:
    """What holds an array's memory: the end of its base chain, through a memoryview."""
    base: object = array
    while isinstance(base, np.ndarray) and base.base is not None:
        base = base.base
    return base.obj if isinstance(base, memoryview) else base


async def test_end_of_stream_is_detected_promptly_not_by_timeout(recording: Path) -> None:
    source = source_for(recording, timeout_s=30.0)  # a timeout-based end would hang the test
    await source.start()
    try:
        for _ in range(COUNT):
            await source.read()
        t0 = time.monotonic()
        with pytest.raises(EndOfStream, match=r"Recording\(known.db3\).*48 frames"):
            await source.read()
        assert time.monotonic() - t0 < 1.0
        with pytest.raises(EndOfStream):  # and it stays ended
            await source.read()
    finally:
        await source.stop()


async def test_rgb8_recording_comes_back_as_bgr(tmp_path: Path) -> None:
    expected = make_frames(6, 64, 48, seed=3)
    path = tmp_path / "viewer.db3"
    write_recording(path, expected, FPS, color_format="rgb8")
    assert_same_frames(await read_all(source_for(path)), expected)


async def test_depth_with_its_own_intrinsics_is_aligned_to_colour(tmp_path: Path) -> None:
    """A recording like a real camera's: depth at another resolution is resampled to colour."""
    color_frames = make_frames(4, 128, 96, seed=5)
    depth_intr = intrinsics(64, 48)
    written = [
        dataclasses.replace(f, depth=np.full((48, 64), 1500, dtype=np.uint16)) for f in color_frames
    ]
    path = tmp_path / "unaligned.db3"
    write_recording(path, written, FPS, depth_intrinsics=depth_intr)
    got = await read_all(source_for(path))
    assert len(got) == 4
    for g, e in zip(got, written, strict=True):
        np.testing.assert_array_equal(g.color, e.color)
        assert g.depth.shape == (96, 128)  # aligned: colour's pixel grid, not depth's
        interior = g.depth[4:-4, 4:-4]
        assert (interior == 1500).all()


async def test_written_buffers_may_be_reused_by_the_producer(tmp_path: Path) -> None:
    """The SDK copies injected pixels: a renderer that reuses one buffer records correctly."""
    expected = make_frames(8, 64, 48, seed=11)
    color = np.zeros_like(expected[0].color)

    def one_buffer() -> Iterator[Frame]:
        for frame in expected:
            color[...] = frame.color
            yield dataclasses.replace(frame, color=color)
        color[...] = 0

    path = tmp_path / "reused.db3"
    write_recording(path, one_buffer(), FPS)
    assert_same_frames(await read_all(source_for(path)), expected)


def test_pace_option_gives_the_file_the_frames_timeline(tmp_path: Path) -> None:
    """Other tools pace by the recorder's arrival stamps, which pace=True makes match."""
    frames = make_frames(10, 32, 24)
    durations = {}
    for pace in (False, True):
        path = tmp_path / f"pace_{pace}.db3"
        write_recording(path, frames, FPS, pace=pace)
        device = rs.context().load_device(str(path))
        durations[pace] = device.as_playback().get_duration().total_seconds()
    assert durations[True] == pytest.approx(9 / FPS, abs=0.05)
    assert durations[False] < 0.1


# --- broken inputs -------------------------------------------------------------------------


@pytest.fixture
def broken_files(tmp_path: Path, recording: Path) -> dict[str, tuple[Path, str]]:
    data = recording.read_bytes()
    truncated = tmp_path / "truncated.db3"
    truncated.write_bytes(data[: len(data) // 2])
    random_db3 = tmp_path / "random.db3"
    random_db3.write_bytes(np.random.default_rng(1).bytes(20_000))
    text_bag = tmp_path / "notes.bag"
    text_bag.write_text("this is not a rosbag\n" * 50)
    wrong_ext = tmp_path / "clip.mp4"
    wrong_ext.write_bytes(data[:1000])
    empty = tmp_path / "empty.db3"
    empty.touch()
    color_only = tmp_path / "color_only.db3"
    write_color_only(color_only)
    return {
        "missing": (tmp_path / "nowhere.db3", "not found"),
        "truncated": (truncated, "not a readable RealSense recording"),
        "random bytes": (random_db3, "not a readable RealSense recording"),
        "text file": (text_bag, "not a readable RealSense recording"),
        "wrong extension": (wrong_ext, "expected a .bag or .db3"),
        "empty": (empty, "empty"),
        "folder": (tmp_path, "not a file"),
        "no depth stream": (
            color_only,
            "no colour + z16 depth pair to play (it holds: Color rgb8)",
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "missing",
        "truncated",
        "random bytes",
        "text file",
        "wrong extension",
        "empty",
        "folder",
        "no depth stream",
    ],
)
async def test_bad_recordings_raise_recording_error_naming_the_file(
    case: str, broken_files: dict[str, tuple[Path, str]]
) -> None:
    path, what = broken_files[case]
    source = source_for(path)
    with pytest.raises(RecordingError) as excinfo:
        await source.start()
    message = str(excinfo.value)
    assert str(path) in message and what in message, message
    await source.stop()  # safe after a failed start
    with pytest.raises(SourceError):
        await source.read()


async def test_stop_is_idempotent_and_read_after_stop_fails(recording: Path) -> None:
    source = source_for(recording)
    await source.stop()  # never started
    await source.start()
    assert (await source.read()).frame_number == 101
    await source.stop()
    await source.stop()
    with pytest.raises(SourceError, match="after stop"):
        await source.read()


def test_writer_rejects_bad_output_and_bad_frames(tmp_path: Path) -> None:
    frames = make_frames(3, 32, 24)
    with pytest.raises(RecordingError, match=r"old\.bag.*\.db3"):
        write_recording(tmp_path / "old.bag", frames, FPS)
    with pytest.raises(RecordingError, match="no frames"):
        write_recording(tmp_path / "none.db3", [], FPS)
    with pytest.raises(RecordingError, match="does not exist"):
        write_recording(tmp_path / "missing" / "x.db3", frames, FPS)
    odd = dataclasses.replace(frames[2], color=np.zeros((10, 10, 3), np.uint8))
    path = tmp_path / "odd.db3"
    with pytest.raises(RecordingError, match=r"odd\.db3: frame 2 .*colour must be uint8"):
        write_recording(path, [*frames[:2], odd], FPS)
    assert not path.exists(), "a partly written recording was left behind"
    fine_scale = [dataclasses.replace(f, depth_scale=2.0**-12) for f in frames]
    with pytest.raises(RecordingError, match=r"depth scale 0\.000244140625 .* 6 decimals"):
        write_recording(tmp_path / "fine.db3", fine_scale, FPS)
    backwards = dataclasses.replace(frames[1], frame_number=frames[0].frame_number)
    with pytest.raises(RecordingError, match="frame numbers must increase"):
        write_recording(tmp_path / "back.db3", [frames[0], backwards], FPS)


# --- live camera ---------------------------------------------------------------------------

no_camera = pytest.mark.skipif(
    len(rs.context().query_devices()) > 0, reason="a RealSense camera is connected"
)


@no_camera
async def test_live_start_without_a_camera_raises_camera_error_quickly() -> None:
    source = RealSenseSource(RealSenseCamera(serial="123456789"))
    assert str(source) == "RealSense(123456789)"
    t0 = time.monotonic()
    with pytest.raises(CameraError, match="no RealSense camera found"):
        await source.start()
    # pipeline.start() alone would wait ~15 s for a device before failing.
    assert time.monotonic() - t0 < 2.0
    await source.stop()


@no_camera
def test_record_live_without_a_camera_raises_camera_error(tmp_path: Path) -> None:
    out = tmp_path / "live.db3"
    with pytest.raises(CameraError, match="no RealSense camera found"):
        record_live(RealSenseCamera(), out, duration_s=1.0)
    assert not out.exists()
    with pytest.raises(RecordingError, match=r"\.db3"):
        record_live(RealSenseCamera(), tmp_path / "live.bag", duration_s=1.0)


async def test_live_camera_loss_reconnects_with_backoff(
    monkeypatch: pytest.MonkeyPatch, recording: Path, frames: list[Frame]
) -> None:
    """Unplug: frames stop and the camera is gone. The source warns, retries with the
    configured backoff (failing twice) and delivers frames again, without raising.

    The 'camera' is a recording played without end detection, so running out of frames looks
    exactly like a device that stopped sending."""
    opens: list[str] = []

    def open_live(_config: RealSenseCamera) -> object:
        opens.append("open")
        if len(opens) in (2, 3):
            raise CameraError("no RealSense camera found")
        stream = rs_playback.open_recording(RecordingCamera(path=recording, real_time=False))
        return dataclasses.replace(stream, playback=None, serial="FAKE42")

    monkeypatch.setattr(rs_live, "open_live", open_live)
    monkeypatch.setattr(rs_live, "device_present", lambda serial: False)
    backoff = Backoff(initial_s=0.01, factor=3.0, max_s=1.0)
    source = RealSenseSource(RealSenseCamera(frame_timeout_s=0.2, reconnect=backoff))
    with capture_logs() as logs:
        await source.start()
        try:
            got = [await asyncio.wait_for(source.read(), 5) for _ in range(COUNT + 3)]
        finally:
            await source.stop()
    assert [f.frame_number for f in got] == [f.frame_number for f in frames] + [101, 102, 103]
    assert len(opens) == 4 and str(source) == "RealSense(FAKE42)"
    events = [entry["event"] for entry in logs if entry["log_level"] == "warning"]
    assert events[:2] == ["camera.frame_timeout", "camera.lost"]
    assert events.count("camera.reconnect_failed") == 2 and events[-1] == "camera.reconnected"
    delays = [e["in_s"] for e in logs if e["event"] == "camera.reconnecting"]
    assert delays == [backoff.delay(0), backoff.delay(1), backoff.delay(2)]


async def test_live_device_error_reconnects(
    monkeypatch: pytest.MonkeyPatch, recording: Path
) -> None:
    """A RuntimeError from the SDK while waiting (a USB error) is a lost device, not a crash."""
    opens = 0

    class FailingPipeline:
        def __init__(self, inner: object) -> None:
            self.inner, self.calls = inner, 0

        def try_wait_for_frames(self, timeout_ms: int) -> object:
            self.calls += 1
            if self.calls == 3:
                raise RuntimeError("Frame didn't arrive: USB error")
            return self.inner.try_wait_for_frames(timeout_ms)  # type: ignore[attr-defined]

        def stop(self) -> None:
            self.inner.stop()  # type: ignore[attr-defined]

    def open_live(_config: RealSenseCamera) -> object:
        nonlocal opens
        opens += 1
        stream = rs_playback.open_recording(RecordingCamera(path=recording, real_time=False))
        return dataclasses.replace(stream, pipeline=FailingPipeline(stream.pipeline))

    monkeypatch.setattr(rs_live, "open_live", open_live)
    source = RealSenseSource(RealSenseCamera(reconnect=Backoff(initial_s=0.01)))
    with capture_logs() as logs:
        await source.start()
        try:
            numbers = [(await source.read()).frame_number for _ in range(4)]
        finally:
            await source.stop()
    assert numbers == [101, 102, 101, 102] and opens == 2
    lost = [e for e in logs if e["event"] == "camera.lost"]
    assert len(lost) == 1 and "USB error" in lost[0]["reason"]


async def test_full_size_round_trip(tmp_path: Path) -> None:
    expected = make_frames(12, 640, 480, seed=2)
    path = tmp_path / "vga.db3"
    write_recording(path, expected, FPS)
    assert_same_frames(await read_all(source_for(path)), expected)
